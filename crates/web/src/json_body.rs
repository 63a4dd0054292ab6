//! Request bodies of both apps' JSON APIs: a body must say it is JSON (`Content-Type:
//! application/json`) and may not repeat a key. serde_json keeps the last of two equal keys
//! without a word, so `{"rater": "ana", "rater": "bob"}` would be whichever a proxy or a log
//! did not show; such a body is refused instead.

use axum::http::{HeaderMap, header};
use serde::de::{Deserialize, Deserializer, MapAccess, SeqAccess, Visitor};
use serde_json::{Map, Value};

/// Why a body was refused.
#[derive(Debug, PartialEq)]
pub enum BodyError {
    /// Not declared as JSON (answer 415).
    MediaType(String),
    /// Not a JSON object, or a key repeated (answer 400).
    Bad(String),
}

/// Checks the declared content type: `application/json`, parameters allowed.
pub fn require_json(headers: &HeaderMap) -> Result<(), BodyError> {
    let ct = headers.get(header::CONTENT_TYPE).map(|v| v.to_str().unwrap_or("(not text)").to_string());
    match ct.as_deref().map(|c| c.split(';').next().unwrap_or("").trim().to_ascii_lowercase()) {
        Some(c) if c == "application/json" => Ok(()),
        _ => Err(BodyError::MediaType(format!("Content-Type: must be application/json, got {}", ct.as_deref().unwrap_or("none")))),
    }
}

/// The body as a JSON object; a repeated key at any depth is an error naming it.
pub fn object(body: &[u8]) -> Result<Map<String, Value>, BodyError> {
    let mut de = serde_json::Deserializer::from_slice(body);
    Unique::deserialize(&mut de).map_err(|e| BodyError::Bad(if e.to_string().starts_with("duplicate key") { format!("body: {e}") } else { format!("body: not JSON ({e})") }))?;
    match serde_json::from_slice::<Value>(body) {
        Ok(Value::Object(m)) => Ok(m),
        Ok(_) => Err(BodyError::Bad("body: must be a JSON object".into())),
        Err(e) => Err(BodyError::Bad(format!("body: not JSON ({e})"))),
    }
}

/// A JSON value read only to find repeated keys.
struct Unique;

impl<'de> Deserialize<'de> for Unique {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Unique, D::Error> {
        d.deserialize_any(UniqueVisitor)
    }
}

struct UniqueVisitor;

impl<'de> Visitor<'de> for UniqueVisitor {
    type Value = Unique;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Unique, A::Error> {
        let mut seen = std::collections::HashSet::new();
        while let Some(k) = map.next_key::<String>()? {
            if !seen.insert(k.clone()) {
                return Err(serde::de::Error::custom(format!("duplicate key \"{k}\"")));
            }
            map.next_value::<Unique>()?;
        }
        Ok(Unique)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Unique, A::Error> {
        while seq.next_element::<Unique>()?.is_some() {}
        Ok(Unique)
    }
    fn visit_bool<E>(self, _: bool) -> Result<Unique, E> {
        Ok(Unique)
    }
    fn visit_i64<E>(self, _: i64) -> Result<Unique, E> {
        Ok(Unique)
    }
    fn visit_u64<E>(self, _: u64) -> Result<Unique, E> {
        Ok(Unique)
    }
    fn visit_f64<E>(self, _: f64) -> Result<Unique, E> {
        Ok(Unique)
    }
    fn visit_str<E>(self, _: &str) -> Result<Unique, E> {
        Ok(Unique)
    }
    fn visit_unit<E>(self) -> Result<Unique, E> {
        Ok(Unique)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_repeated_key_at_any_depth_is_refused_and_named() {
        assert_eq!(object(br#"{"rater": "ana", "stars": 3, "rater": "bob"}"#), Err(BodyError::Bad("body: duplicate key \"rater\" at line 1 column 36".into())));
        assert!(matches!(object(br#"{"comments": {"A": "x", "A": "y"}}"#), Err(BodyError::Bad(e)) if e.contains("duplicate key \"A\"")));
        assert!(object(br#"{"order": ["A", "A"], "c": {"a": 1}, "d": {"a": 2}}"#).is_ok(), "repeated values and keys in different objects are fine");
        assert!(matches!(object(b"[1]"), Err(BodyError::Bad(e)) if e.contains("must be a JSON object")));
        assert!(matches!(object(b"{"), Err(BodyError::Bad(e)) if e.contains("not JSON")));
    }

    #[test]
    fn only_json_content_types_pass() {
        let with = |v: &str| {
            let mut h = HeaderMap::new();
            h.insert(header::CONTENT_TYPE, v.parse().unwrap());
            require_json(&h)
        };
        assert!(with("application/json").is_ok() && with("Application/JSON; charset=utf-8").is_ok());
        for bad in ["text/plain", "application/x-www-form-urlencoded", "application/jsonp"] {
            assert!(matches!(with(bad), Err(BodyError::MediaType(_))), "{bad}");
        }
        assert_eq!(require_json(&HeaderMap::new()), Err(BodyError::MediaType("Content-Type: must be application/json, got none".into())));
    }
}
