//! Request bodies of both apps' JSON APIs: a body must say it is JSON (`Content-Type:
//! application/json`) and may not repeat a key. serde_json keeps the last of two equal keys
//! without a word, so `{"rater": "ana", "rater": "bob"}` would be whichever a proxy or a log
//! did not show; such a body is refused instead.
//!
//! [`JsonBody<T>`] is the extractor both apps' handlers take their bodies through: the
//! checks above, then serde into `T` (whose fields are typed and `deny_unknown_fields`), and
//! every refusal an [`ApiError`] whose reason starts with the field it is about.

use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::{HeaderMap, header};
use serde::de::{Deserialize, DeserializeOwned, Deserializer, MapAccess, SeqAccess, Visitor};

use crate::errors::ApiError;

/// A JSON request body deserialised into `T`. An empty body is `{}` (so a missing field is
/// named, not "EOF"); otherwise it must be declared `application/json` (415) and hold no
/// repeated key (400); a field serde refuses is a 400 naming its path (`order[2]`,
/// `comments.A`).
#[derive(Debug)]
pub struct JsonBody<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for JsonBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<JsonBody<T>, ApiError> {
        let headers = req.headers().clone();
        let body = Bytes::from_request(req, state).await.map_err(|e| if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE { ApiError::TooLarge("body: too large".into()) } else { ApiError::BadRequest(format!("body: {}", e.body_text())) })?;
        parse(&headers, &body).map(JsonBody)
    }
}

/// What [`JsonBody`] does with a body that has arrived.
pub fn parse<T: DeserializeOwned>(headers: &HeaderMap, body: &[u8]) -> Result<T, ApiError> {
    let body: &[u8] = if body.iter().all(u8::is_ascii_whitespace) {
        b"{}"
    } else {
        require_json(headers).map_err(ApiError::from)?;
        unique_keys(body).map_err(ApiError::from)?;
        // serde reads a struct from an array too, field by position: `[3, 5, "ana"]` would
        // be a rating. Bodies are objects.
        if body.iter().find(|b| !b.is_ascii_whitespace()) != Some(&b'{') {
            return Err(ApiError::BadRequest("body: must be a JSON object".into()));
        }
        body
    };
    serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_slice(body)).map_err(|e| ApiError::BadRequest(field_error(&e)))
}

impl From<BodyError> for ApiError {
    fn from(e: BodyError) -> ApiError {
        match e {
            BodyError::MediaType(e) => ApiError::UnsupportedMedia(e),
            BodyError::Bad(e) => ApiError::BadRequest(e),
        }
    }
}

/// serde's refusal as `field: reason`: the path of the value refused, or for an error of the
/// object itself (a missing or unknown field) the field serde names.
fn field_error(e: &serde_path_to_error::Error<serde_json::Error>) -> String {
    let msg = e.inner().to_string();
    // serde_json adds where in the text; the field's name says more.
    let msg = msg.rsplit_once(" at line ").map_or(msg.as_str(), |(m, _)| m);
    let path = e.path().to_string();
    let named = |prefix: &str| msg.strip_prefix(prefix).and_then(|r| r.split_once('`'));
    // An unknown field's path is the field itself (at the top, or inside an object).
    if let Some((f, rest)) = named("unknown field `") {
        let at = if path == "." { f } else { path.as_str() };
        return format!("{at}: unknown field ({})", rest.trim_start_matches(", ").replace('`', ""));
    }
    if path != "." {
        return format!("{path}: {msg}");
    }
    if let Some((f, _)) = named("missing field `") {
        format!("{f}: missing")
    } else if let Some((f, _)) = named("duplicate field `") {
        format!("body: duplicate key \"{f}\"")
    } else if msg.starts_with("invalid type") {
        format!("body: must be a JSON object ({msg})")
    } else {
        format!("body: {msg}")
    }
}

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

/// Refuses a body that is not JSON or repeats a key at any depth (naming it); whether it
/// is an object of the right fields is the typed deserialisation's to say.
pub fn unique_keys(body: &[u8]) -> Result<(), BodyError> {
    let mut de = serde_json::Deserializer::from_slice(body);
    Unique::deserialize(&mut de).and_then(|_| de.end()).map_err(|e| BodyError::Bad(if e.to_string().starts_with("duplicate key") { format!("body: {e}") } else { format!("body: not JSON ({e})") }))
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
        assert_eq!(unique_keys(br#"{"rater": "ana", "stars": 3, "rater": "bob"}"#), Err(BodyError::Bad("body: duplicate key \"rater\" at line 1 column 36".into())));
        assert!(matches!(unique_keys(br#"{"comments": {"A": "x", "A": "y"}}"#), Err(BodyError::Bad(e)) if e.contains("duplicate key \"A\"")));
        assert!(unique_keys(br#"{"order": ["A", "A"], "c": {"a": 1}, "d": {"a": 2}}"#).is_ok(), "repeated values and keys in different objects are fine");
        assert!(matches!(unique_keys(b"{"), Err(BodyError::Bad(e)) if e.contains("not JSON")));
        assert!(matches!(unique_keys(b"{} x"), Err(BodyError::Bad(e)) if e.contains("not JSON")), "trailing characters");
        // A body that is JSON but not an object is refused by the typed read.
        #[derive(Debug, serde::Deserialize)]
        #[allow(dead_code)]
        struct T {
            a: u8,
        }
        let mut h = HeaderMap::new();
        h.insert(header::CONTENT_TYPE, "application/json".parse().unwrap());
        assert!(matches!(parse::<T>(&h, b"[1]"), Err(ApiError::BadRequest(e)) if e.starts_with("body: must be a JSON object")));
        assert!(matches!(parse::<T>(&h, b" 7"), Err(ApiError::BadRequest(e)) if e.starts_with("body: must be a JSON object")));
        assert_eq!(parse::<T>(&h, b" {\"a\": 2}").unwrap().a, 2);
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
