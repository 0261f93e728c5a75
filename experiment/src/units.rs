//! Human units in experiment files: durations (`"10ms"`, `"1.5 s"`, `"250us"`, `"10min"`) and
//! percentages (`"5%"` or `0.05`).
//!
//! Experiment files are written by people who think in milliseconds and percent; a bare number
//! of nanoseconds invites factor-of-a-million mistakes. Every duration in the file therefore
//! carries its unit, and a missing or unknown unit is an error that lists the accepted forms.

use core::fmt;

pub use ncs_protocol::duration_text::{
    DURATION_EXPECTED, DurationParseError, format_duration, parse_duration, parse_signed_duration,
};
use ncs_protocol::time::TimeDelta;
use serde::de::{self, Unexpected, Visitor};
use serde::{Deserializer, Serializer};

/// What a percentage must look like, for error messages.
pub const PERCENT_EXPECTED: &str = "a percentage such as \"5%\", or a fraction from 0 to 1";

struct DurationVisitor {
    signed: bool,
}

impl Visitor<'_> for DurationVisitor {
    type Value = TimeDelta;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(DURATION_EXPECTED)
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<TimeDelta, E> {
        let parsed = if self.signed {
            parse_signed_duration(v)
        } else {
            parse_duration(v)
        };
        parsed.map_err(|_| E::invalid_value(Unexpected::Str(v), &self))
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<TimeDelta, E> {
        // A bare zero is unambiguous; any other bare number lacks its unit.
        if v == 0 {
            Ok(TimeDelta::ZERO)
        } else {
            Err(E::invalid_value(Unexpected::Signed(v), &self))
        }
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<TimeDelta, E> {
        if v == 0 {
            Ok(TimeDelta::ZERO)
        } else {
            Err(E::invalid_value(Unexpected::Unsigned(v), &self))
        }
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<TimeDelta, E> {
        Err(E::invalid_value(Unexpected::Float(v), &self))
    }
}

/// `#[serde(with = "units::duration")]` for a non-negative [`TimeDelta`].
pub mod duration {
    use super::*;

    /// Deserialize from a string with a unit.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<TimeDelta, D::Error> {
        d.deserialize_any(DurationVisitor { signed: false })
    }

    /// Serialize as a string with a unit.
    pub fn serialize<S: Serializer>(v: &TimeDelta, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format_duration(*v))
    }
}

/// `#[serde(with = "units::signed_duration")]` for a [`TimeDelta`] that may be negative.
pub mod signed_duration {
    use super::*;

    /// Deserialize from a string with a unit.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<TimeDelta, D::Error> {
        d.deserialize_any(DurationVisitor { signed: true })
    }

    /// Serialize as a string with a unit.
    pub fn serialize<S: Serializer>(v: &TimeDelta, s: S) -> Result<S::Ok, S::Error> {
        let text = if v.as_nanos() < 0 {
            format!("-{}", format_duration(-*v))
        } else {
            format_duration(*v)
        };
        s.serialize_str(&text)
    }
}

/// Parse a percentage: `"5%"`, `"0.5 %"`, or a fraction `0.05`. Returns the fraction.
pub fn parse_percent(text: &str) -> Option<f64> {
    let t = text.trim();
    let fraction = match t.strip_suffix('%') {
        Some(p) => p.trim().parse::<f64>().ok()? / 100.0,
        None => t.parse::<f64>().ok()?,
    };
    (fraction.is_finite() && (0.0..=1.0).contains(&fraction)).then_some(fraction)
}

struct PercentVisitor;

impl Visitor<'_> for PercentVisitor {
    type Value = f64;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(PERCENT_EXPECTED)
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<f64, E> {
        parse_percent(v).ok_or_else(|| E::invalid_value(Unexpected::Str(v), &self))
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<f64, E> {
        if v.is_finite() && (0.0..=1.0).contains(&v) {
            Ok(v)
        } else {
            Err(E::invalid_value(Unexpected::Float(v), &self))
        }
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<f64, E> {
        match v {
            0 => Ok(0.0),
            1 => Ok(1.0),
            _ => Err(E::invalid_value(Unexpected::Signed(v), &self)),
        }
    }
}

/// `#[serde(with = "units::percent")]` for a fraction in `[0, 1]`.
pub mod percent {
    use super::*;

    /// Deserialize from `"5%"` or `0.05`.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        d.deserialize_any(PercentVisitor)
    }

    /// Serialize as `"5%"`.
    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format!("{}%", v * 100.0))
    }
}

/// The JSON Schema of a percentage (`"5%"` or a fraction), for `#[schemars(with = ...)]`.
#[derive(Debug)]
pub struct PercentSchema;

impl schemars::JsonSchema for PercentSchema {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Percent".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "anyOf": [
                { "type": "string", "pattern": r"^\s*[0-9.]+\s*%\s*$" },
                { "type": "number", "minimum": 0, "maximum": 1 },
            ],
            "description": PERCENT_EXPECTED,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_parse_with_every_unit() {
        assert_eq!(parse_duration("10ms").unwrap(), TimeDelta::from_millis(10));
        assert_eq!(
            parse_duration("1.5 s").unwrap(),
            TimeDelta::from_millis(1500)
        );
        assert_eq!(
            parse_duration("250us").unwrap(),
            TimeDelta::from_micros(250)
        );
        assert_eq!(
            parse_duration("250µs").unwrap(),
            TimeDelta::from_micros(250)
        );
        assert_eq!(parse_duration("7ns").unwrap(), TimeDelta::from_nanos(7));
        assert_eq!(
            parse_duration("10min").unwrap(),
            TimeDelta::from_millis(600_000)
        );
        assert_eq!(
            parse_signed_duration("-5ms").unwrap(),
            TimeDelta::from_millis(-5)
        );
    }

    #[test]
    fn durations_without_a_known_unit_are_refused() {
        for bad in ["10", "ms", "10 parsecs", "", "1e400s", "-5ms", "NaNs"] {
            assert!(parse_duration(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn formatting_round_trips() {
        for d in [
            TimeDelta::from_millis(10),
            TimeDelta::from_nanos(1234),
            TimeDelta::from_millis(600_000),
            TimeDelta::from_micros(1500),
        ] {
            assert_eq!(parse_duration(&format_duration(d)).unwrap(), d);
        }
    }

    #[test]
    fn percentages() {
        assert_eq!(parse_percent("5%"), Some(0.05));
        assert_eq!(parse_percent("0.05"), Some(0.05));
        assert_eq!(parse_percent("150%"), None);
        assert_eq!(parse_percent("five"), None);
    }
}
