//! The rating API's typed fields: [`Stars`] and [`RaterName`], each checked once where it is
//! made (`TryFrom`, and serde through it), so a handler holding one knows it is valid.

use serde::de::{self, Deserialize, Deserializer, Visitor};

/// A rating: 0 stars (a collision) or 1–5 (SPEC "Human reward").
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Stars(u8);

impl Stars {
    /// The number of stars.
    pub fn get(self) -> u8 {
        self.0
    }
    /// Its reward, −1 … +1 (paper §III-C).
    pub fn reward(self) -> f64 {
        cinedrone_reward::stars_to_reward(self.0 as i64).expect("Stars holds 0-5 only")
    }
}

/// Why a number is not a rating.
#[derive(Debug, PartialEq, thiserror::Error)]
#[error("must be an integer 0-5 (0 = collision), got {0}")]
pub struct NotStars(pub i64);

impl TryFrom<i64> for Stars {
    type Error = NotStars;
    fn try_from(n: i64) -> Result<Stars, NotStars> {
        u8::try_from(n).ok().filter(|s| *s <= 5).map(Stars).ok_or(NotStars(n))
    }
}

impl<'de> Deserialize<'de> for Stars {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Stars, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Stars;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an integer 0-5 (0 = collision)")
            }
            fn visit_i64<E: de::Error>(self, n: i64) -> Result<Stars, E> {
                Stars::try_from(n).map_err(E::custom)
            }
            fn visit_u64<E: de::Error>(self, n: u64) -> Result<Stars, E> {
                Stars::try_from(i64::try_from(n).unwrap_or(i64::MAX)).map_err(E::custom)
            }
        }
        d.deserialize_i64(V)
    }
}

/// A rater's name as stored: in Unicode NFC, so that "é" typed as one character or as e + a
/// combining accent is one rater, not two. It is 1–64 characters, without control
/// characters, and shows something: a name of only spaces or invisible characters
/// (zero-width spaces, joiners, bidi controls, variation selectors) is refused.
#[derive(Clone, Debug, PartialEq, Eq, Hash, serde::Serialize)]
pub struct RaterName(String);

impl RaterName {
    /// The name.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for RaterName {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Why a name is not a rater's name.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum NotAName {
    /// Empty or over 64 characters.
    #[error("must be 1-64 characters, got {0}")]
    Length(usize),
    /// Holds a control character.
    #[error("must not hold control characters")]
    Control,
    /// Shows nothing.
    #[error("must not be blank or only invisible characters")]
    Blank,
}

impl TryFrom<&str> for RaterName {
    type Error = NotAName;
    fn try_from(name: &str) -> Result<RaterName, NotAName> {
        use unicode_normalization::UnicodeNormalization as _;
        let name: String = name.nfc().collect();
        let n = name.chars().count();
        if !(1..=64).contains(&n) {
            return Err(NotAName::Length(n));
        }
        if name.chars().any(char::is_control) {
            return Err(NotAName::Control);
        }
        if name.chars().all(|c| c.is_whitespace() || invisible(c)) {
            return Err(NotAName::Blank);
        }
        Ok(RaterName(name))
    }
}

impl TryFrom<String> for RaterName {
    type Error = NotAName;
    fn try_from(name: String) -> Result<RaterName, NotAName> {
        RaterName::try_from(name.as_str())
    }
}

impl<'de> Deserialize<'de> for RaterName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<RaterName, D::Error> {
        RaterName::try_from(String::deserialize(d)?).map_err(de::Error::custom)
    }
}

/// Unicode's default-ignorable code points: characters that render as nothing.
fn invisible(c: char) -> bool {
    matches!(c as u32,
        0x00AD | 0x034F | 0x061C | 0x115F | 0x1160 | 0x17B4 | 0x17B5 | 0x180B..=0x180F | 0x200B..=0x200F | 0x202A..=0x202E
        | 0x2060..=0x206F | 0x3164 | 0xFE00..=0xFE0F | 0xFEFF | 0xFFA0 | 0xFFF0..=0xFFF8 | 0x1BCA0..=0x1BCA3 | 0x1D173..=0x1D17A | 0xE0000..=0xE0FFF)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stars_are_0_to_5_and_map_to_the_papers_rewards() {
        assert_eq!((0..=5).map(|n| Stars::try_from(n).unwrap().reward()).collect::<Vec<_>>(), [-1.0, -0.5, -0.125, 0.25, 0.625, 1.0]);
        for n in [-1, 6, 256, i64::MAX] {
            assert_eq!(Stars::try_from(n), Err(NotStars(n)));
        }
        assert_eq!(serde_json::from_str::<Stars>("4").unwrap().get(), 4);
        for bad in ["2.5", "\"3\"", "-1", "6", "18446744073709551615", "null"] {
            assert!(serde_json::from_str::<Stars>(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn names_are_nfc_and_must_show_something() {
        assert_eq!(RaterName::try_from("e\u{301}ve").unwrap().as_str(), "\u{e9}ve");
        assert_eq!(RaterName::try_from(""), Err(NotAName::Length(0)));
        assert_eq!(RaterName::try_from("é".repeat(65).as_str()), Err(NotAName::Length(65)));
        assert!(RaterName::try_from("é".repeat(64).as_str()).is_ok());
        assert_eq!(RaterName::try_from("a\u{7}b"), Err(NotAName::Control));
        for blank in ["   ", "\u{200b}\u{200d}", "\u{202e}\u{fe0f}", "\u{3164}"] {
            assert_eq!(RaterName::try_from(blank), Err(NotAName::Blank), "{blank:?}");
        }
        assert_eq!(serde_json::from_str::<RaterName>("\"ana\"").unwrap().as_str(), "ana");
        assert!(serde_json::from_str::<RaterName>("7").is_err());
    }
}
