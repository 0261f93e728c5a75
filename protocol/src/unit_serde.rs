//! serde adapters that read and write a quantity as text with its unit, for the configuration
//! types of the cores: a duration kept as a number in a fixed unit (`f64` milliseconds, `u64`
//! microseconds, `f64` seconds) is written `"500ms"`, `"0.5ms"`, `"10 s"`, a frequency kept in
//! hertz is written `"100Hz"`, `"1kHz"`, an angular frequency kept in rad/s is written
//! `"5rad/s"` (or in hertz, `"0.8Hz"`).
//!
//! Use as `#[serde(rename = "watchdog", with = "ncs_protocol::unit_serde::millis_f64")]`.
//! A bare number other than 0 is refused with the expected form: a number without its unit
//! invites a factor-of-a-thousand mistake.

use core::fmt;

use serde::de::{self, Unexpected, Visitor};
use serde::{Deserializer, Serializer};

use crate::duration_text::{DURATION_EXPECTED, format_duration, parse_duration};
use crate::frequency_text::{
    ANGULAR_FREQUENCY_EXPECTED, FREQUENCY_EXPECTED, format_angular_frequency, format_frequency,
    parse_angular_frequency, parse_frequency,
};
use crate::time::TimeDelta;

struct DurationText;

impl Visitor<'_> for DurationText {
    type Value = TimeDelta;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(DURATION_EXPECTED)
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<TimeDelta, E> {
        parse_duration(v).map_err(|_| E::invalid_value(Unexpected::Str(v), &self))
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<TimeDelta, E> {
        // A bare zero is unambiguous; any other bare number lacks its unit.
        if v == 0 {
            Ok(TimeDelta::ZERO)
        } else {
            Err(E::invalid_type(Unexpected::Signed(v), &self))
        }
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<TimeDelta, E> {
        if v == 0 {
            Ok(TimeDelta::ZERO)
        } else {
            Err(E::invalid_type(Unexpected::Unsigned(v), &self))
        }
    }
}

struct FrequencyText;

impl Visitor<'_> for FrequencyText {
    type Value = f64;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(FREQUENCY_EXPECTED)
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<f64, E> {
        parse_frequency(v).map_err(|_| E::invalid_value(Unexpected::Str(v), &self))
    }
}

struct AngularFrequencyText;

impl Visitor<'_> for AngularFrequencyText {
    type Value = f64;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(ANGULAR_FREQUENCY_EXPECTED)
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<f64, E> {
        parse_angular_frequency(v).map_err(|_| E::invalid_value(Unexpected::Str(v), &self))
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<f64, E> {
        // A bare zero is unambiguous; any other bare number lacks its unit.
        if v == 0 {
            Ok(0.0)
        } else {
            Err(E::invalid_type(Unexpected::Signed(v), &self))
        }
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<f64, E> {
        if v == 0 {
            Ok(0.0)
        } else {
            Err(E::invalid_type(Unexpected::Unsigned(v), &self))
        }
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<f64, E> {
        if v == 0.0 {
            Ok(0.0)
        } else {
            Err(E::invalid_type(Unexpected::Float(v), &self))
        }
    }
}

fn delta<'de, D: Deserializer<'de>>(d: D) -> Result<TimeDelta, D::Error> {
    d.deserialize_any(DurationText)
}

fn from_f64(value: f64, ns_per_unit: f64) -> TimeDelta {
    TimeDelta::from_nanos((value * ns_per_unit).round() as i64)
}

fn to_f64(d: TimeDelta, ns_per_unit: f64) -> f64 {
    d.as_nanos() as f64 / ns_per_unit
}

/// A [`TimeDelta`] written with its unit.
pub mod delta {
    use super::*;

    /// Reads `"10ms"`.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<TimeDelta, D::Error> {
        super::delta(d)
    }

    /// Writes the duration with the largest unit that keeps it whole.
    pub fn serialize<S: Serializer>(v: &TimeDelta, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format_duration(*v))
    }
}

macro_rules! duration_as {
    ($name:ident, $opt:ident, $ty:ty, $ns:expr, $what:literal) => {
        #[doc = concat!("A duration kept as ", $what, ", written with its unit.")]
        pub mod $name {
            use super::*;

            /// Reads a duration with its unit.
            pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<$ty, D::Error> {
                let d = super::delta(d)?;
                Ok(to_f64(d, $ns) as $ty)
            }

            /// Writes the duration with the largest unit that keeps it whole.
            pub fn serialize<S: Serializer>(v: &$ty, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(&format_duration(from_f64(*v as f64, $ns)))
            }
        }

        #[doc = concat!("An optional duration kept as ", $what, ", written with its unit; ",
                            "use with `default` and `skip_serializing_if = \"Option::is_none\"`.")]
        pub mod $opt {
            use super::*;

            /// Reads a duration with its unit (a present key is `Some`).
            pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<$ty>, D::Error> {
                super::$name::deserialize(d).map(Some)
            }

            /// Writes the duration with its unit; `None` writes nothing.
            pub fn serialize<S: Serializer>(v: &Option<$ty>, s: S) -> Result<S::Ok, S::Error> {
                match v {
                    Some(v) => super::$name::serialize(v, s),
                    None => s.serialize_none(),
                }
            }
        }
    };
}

duration_as!(millis_f64, opt_millis_f64, f64, 1e6, "`f64` milliseconds");
duration_as!(secs_f64, opt_secs_f64, f64, 1e9, "`f64` seconds");
duration_as!(micros_u64, opt_micros_u64, u64, 1e3, "`u64` microseconds");
duration_as!(millis_u32, opt_millis_u32, u32, 1e6, "`u32` milliseconds");

/// A frequency kept as `f64` hertz, written with its unit (`"100Hz"`, `"1kHz"`).
pub mod hertz {
    use super::*;

    /// Reads a frequency with its unit.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        d.deserialize_any(FrequencyText)
    }

    /// Writes the frequency with its unit.
    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format_frequency(*v))
    }
}

/// An optional frequency kept as `f64` hertz, written with its unit.
pub mod opt_hertz {
    use super::*;

    /// Reads a frequency with its unit (a present key is `Some`).
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
        super::hertz::deserialize(d).map(Some)
    }

    /// Writes the frequency with its unit; `None` writes nothing.
    pub fn serialize<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(v) => super::hertz::serialize(v, s),
            None => s.serialize_none(),
        }
    }
}

/// An angular frequency kept as `f64` rad/s, written with its unit (`"5rad/s"`, or `"0.8Hz"`
/// for `2π · 0.8` rad/s); a bare `0` is taken.
pub mod rad_per_s {
    use super::*;

    /// Reads an angular frequency with its unit.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        d.deserialize_any(AngularFrequencyText)
    }

    /// Writes the angular frequency in rad/s.
    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format_angular_frequency(*v))
    }
}

/// The JSON Schema of a duration written with its unit, for `#[schemars(with = ...)]` on a
/// field read by one of the duration adapters.
#[derive(Debug)]
pub struct DurationSchema;

impl schemars::JsonSchema for DurationSchema {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Duration".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "string",
            "pattern": DURATION_PATTERN,
            "description": DURATION_EXPECTED,
            "examples": ["10ms", "0.5ms", "10 s"],
        })
    }
}

/// A duration that may be negative (`"-5ms"`), for `#[schemars(with = ...)]`.
#[derive(Debug)]
pub struct SignedDurationSchema;

impl schemars::JsonSchema for SignedDurationSchema {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "SignedDuration".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "string",
            "pattern": SIGNED_DURATION_PATTERN,
            "description": "a duration with a unit, may be negative (e.g. \"-5ms\")",
            "examples": ["-5ms", "250us"],
        })
    }
}

/// A frequency written with its unit, for `#[schemars(with = ...)]` on a field read by
/// [`hertz`] or [`opt_hertz`].
#[derive(Debug)]
pub struct FrequencySchema;

impl schemars::JsonSchema for FrequencySchema {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Frequency".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "string",
            "pattern": FREQUENCY_PATTERN,
            "description": FREQUENCY_EXPECTED,
            "examples": ["100Hz", "1kHz"],
        })
    }
}

/// An angular frequency written with its unit, for `#[schemars(with = ...)]` on a field read
/// by [`rad_per_s`].
#[derive(Debug)]
pub struct AngularFrequencySchema;

impl schemars::JsonSchema for AngularFrequencySchema {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "AngularFrequency".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "string",
            "pattern": ANGULAR_FREQUENCY_PATTERN,
            "description": ANGULAR_FREQUENCY_EXPECTED,
            "examples": ["5rad/s", "0.8Hz"],
        })
    }
}

/// What [`crate::duration_text::parse_duration`] reads, as a regular expression.
pub const DURATION_PATTERN: &str = r"^\s*[0-9.]+\s*(ns|us|µs|ms|s|min)\s*$";
/// What [`crate::duration_text::parse_signed_duration`] reads, as a regular expression.
pub const SIGNED_DURATION_PATTERN: &str = r"^\s*-?[0-9.]+\s*(ns|us|µs|ms|s|min)\s*$";
/// What [`crate::frequency_text::parse_frequency`] reads, as a regular expression.
pub const FREQUENCY_PATTERN: &str = r"^\s*[0-9.]+\s*(Hz|hz|kHz|khz|MHz)\s*$";
/// What [`crate::frequency_text::parse_angular_frequency`] reads, as a regular expression.
pub const ANGULAR_FREQUENCY_PATTERN: &str = r"^\s*[0-9.]+\s*(rad/s|Hz|hz|kHz|khz|MHz)\s*$";

#[cfg(test)]
mod tests {
    use serde::{Deserialize, Serialize};

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Config {
        #[serde(with = "super::millis_f64")]
        watchdog: f64,
        #[serde(with = "super::micros_u64")]
        offset: u64,
        #[serde(with = "super::secs_f64")]
        start: f64,
        #[serde(with = "super::hertz")]
        rate: f64,
        #[serde(
            default,
            with = "super::opt_millis_f64",
            skip_serializing_if = "Option::is_none"
        )]
        budget: Option<f64>,
    }

    #[test]
    fn quantities_read_and_write_with_their_units() {
        let c: Config = serde_json::from_str(
            r#"{"watchdog": "0.5 s", "offset": "500us", "start": "1500ms", "rate": "1kHz"}"#,
        )
        .unwrap();
        assert_eq!(
            c,
            Config {
                watchdog: 500.0,
                offset: 500,
                start: 1.5,
                rate: 1000.0,
                budget: None
            }
        );
        let text = serde_json::to_string(&c).unwrap();
        assert_eq!(
            text,
            r#"{"watchdog":"500ms","offset":"500us","start":"1500ms","rate":"1kHz"}"#
        );
        assert_eq!(serde_json::from_str::<Config>(&text).unwrap(), c);
    }

    #[test]
    fn decimal_milliseconds_keep_their_value() {
        for (text, ms) in [("10.9ms", 10.9), ("0.5ms", 0.5), ("10.14ms", 10.14)] {
            let json =
                format!(r#"{{"watchdog": "{text}", "offset": 0, "start": 0, "rate": "1Hz"}}"#);
            let c: Config = serde_json::from_str(&json).unwrap();
            assert_eq!(c.watchdog, ms, "{text}");
        }
    }

    #[test]
    fn bare_numbers_are_refused_with_the_form() {
        let e = serde_json::from_str::<Config>(
            r#"{"watchdog": 500, "offset": 0, "start": 0, "rate": "1Hz"}"#,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("a duration with a unit"), "{e}");
        let e = serde_json::from_str::<Config>(
            r#"{"watchdog": 0, "offset": 0, "start": 0, "rate": 100}"#,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("a frequency with a unit"), "{e}");
    }

    #[test]
    fn angular_frequencies_read_in_rad_per_s_or_hertz_and_refuse_bare_numbers() {
        #[derive(Debug, Deserialize, Serialize)]
        struct Sine {
            #[serde(with = "super::rad_per_s")]
            w: f64,
        }
        let read = |json: &str| serde_json::from_str::<Sine>(json).map(|s| s.w);
        assert_eq!(read(r#"{"w": "5rad/s"}"#).unwrap(), 5.0);
        assert_eq!(read(r#"{"w": "1Hz"}"#).unwrap(), core::f64::consts::TAU);
        assert_eq!(read(r#"{"w": 0}"#).unwrap(), 0.0);
        for bad in [r#"{"w": 5}"#, r#"{"w": 5.0}"#, r#"{"w": "5"}"#] {
            let e = read(bad).unwrap_err().to_string();
            assert!(e.contains("an angular frequency with a unit"), "{bad}: {e}");
        }
        let text = serde_json::to_string(&Sine { w: 2.5 }).unwrap();
        assert_eq!(text, r#"{"w":"2.5rad/s"}"#);
    }
}
