//! The `[rate]` table of a training config: the live rating app's settings. The agent keeps
//! the table as written (`TrainConfig::rate`); this is where it is read and checked.

use cinedrone_agent::TrainConfig;
use cinedrone_agent::config::table_into;
use cinedrone_sim::ConfigError;
use cinedrone_world::Range;
use serde::{Deserialize, Serialize};

/// What an unrated step becomes when `[rate] timeout_s` runs out.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RateFallback {
    /// The transition is not stored (the step is recorded as skipped).
    #[default]
    Skip,
    /// The step's hand-crafted reward stands in (recorded as such).
    Handcrafted,
}

/// The live rating app (`[rate]`, `cinedrone rate`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RateConfig {
    /// A step closes this many seconds after its first rating, unless every present rater
    /// has rated it before (default 5.0; 0.1–3600).
    pub window_s: f64,
    /// Seconds an open step waits for its first rating before `fallback` applies; absent
    /// waits for ever (default absent; 0.1–86400 when given).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timeout_s: Option<f64>,
    /// What a step nobody rated within `timeout_s` becomes (default "skip": the transition is
    /// not stored; "handcrafted": its hand-crafted reward).
    pub fallback: RateFallback,
    /// A rater counts as present (a step waits for them) for this many seconds after their
    /// last request (default 30; 1–3600).
    pub presence_s: f64,
    /// Camera frames per second of the live stream at speed 1 (default 10, the simulation
    /// tick; 1–30). Faster runs skip frames to keep the stream at most this rate.
    pub stream_fps: f64,
    /// JPEG quality of the streamed frames (default 80; 10–100).
    pub jpeg_quality: u8,
}

impl Default for RateConfig {
    fn default() -> Self {
        RateConfig { window_s: 5.0, timeout_s: None, fallback: RateFallback::Skip, presence_s: 30.0, stream_fps: 10.0, jpeg_quality: 80 }
    }
}

impl RateConfig {
    /// The `[rate]` table of a training config, resolved (absent keys take their defaults)
    /// and checked.
    pub fn from_train(cfg: &TrainConfig) -> Result<RateConfig, ConfigError> {
        let rate: RateConfig = table_into(cfg.rate.clone(), "rate", None)?;
        rate.validate()?;
        Ok(rate)
    }

    /// The config as the `[rate]` table of a training config.
    pub fn to_table(&self) -> toml::Table {
        toml::Table::try_from(self).expect("a rate config serialises as a table")
    }

    /// Checks every value; errors name the field as `rate.FIELD`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let err = |field: &str, reason: String| Err(ConfigError { path: None, field: format!("rate.{field}"), reason });
        let seconds = |lo, hi| Range::closed(lo, hi).unit("s");
        seconds(0.1, 3600.0).check(self.window_s).or_else(|why| err("window_s", why))?;
        if let Some(t) = self.timeout_s {
            seconds(0.1, 86_400.0).check(t).or_else(|why| err("timeout_s", why))?;
        }
        seconds(1.0, 3600.0).check(self.presence_s).or_else(|why| err("presence_s", why))?;
        Range::closed(1.0, 30.0).unit("frames per second").check(self.stream_fps).or_else(|why| err("stream_fps", why))?;
        if !(10..=100).contains(&self.jpeg_quality) {
            return err("jpeg_quality", format!("must be 10-100, got {}", self.jpeg_quality));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_resolves_checks_and_round_trips() {
        let mut cfg = TrainConfig::from_toml("[rate]\nwindow_s = 2.5\n", None).unwrap();
        let rate = RateConfig::from_train(&cfg).unwrap();
        assert_eq!(rate, RateConfig { window_s: 2.5, ..RateConfig::default() });
        cfg.rate = rate.to_table();
        assert_eq!(RateConfig::from_train(&TrainConfig::from_toml(&cfg.to_toml(), None).unwrap()).unwrap(), rate);
        for (text, field) in [("[rate]\nwindow_s = 0\n", "rate.window_s"), ("[rate]\njpeg_quality = 5\n", "rate.jpeg_quality"), ("[rate]\nnosuch = 1\n", "rate.nosuch"), ("[rate]\nfallback = \"maybe\"\n", "rate.fallback")] {
            let e = RateConfig::from_train(&TrainConfig::from_toml(text, None).unwrap()).unwrap_err();
            assert_eq!(e.field, field, "{text}: {e}");
        }
    }
}
