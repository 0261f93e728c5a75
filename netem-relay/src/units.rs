//! Human units for impairment knobs: durations (`10ms`), probabilities (`5%`), rates (`10mbit`).
//!
//! Profiles are written by people and copied from `tc` command lines, so the accepted forms follow
//! `tc`'s conventions where they exist: `bps` means **bytes** per second and `bit` bits per
//! second, exactly as in `tc(8)`; SI prefixes are powers of 1000 (`kbit` = 1000 bit/s), and the
//! binary ones (`kibit`, `mibps`, ...) powers of 1024. A bare number is bytes per second for a
//! rate and a fraction in `[0, 1]` for a probability; a bare number is *rejected* for a duration,
//! because "10" could mean seconds (TOML habit) or milliseconds (netem's habit) and a wrong guess
//! is an experiment silently run with a delay a thousand times off.
//!
//! Every parse error names what was given and the accepted forms; [`parse_for_key`] adds the key,
//! for command-line flags that do not go through serde.

use core::fmt;
use core::str::FromStr;

use ncs_protocol::time::TimeDelta;
use serde::de::{self, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A value that could not be parsed, with the forms that would have been accepted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{value}` is not {expected}")]
pub struct UnitError {
    /// The text that was given.
    pub value: String,
    /// The accepted forms, in words.
    pub expected: &'static str,
}

/// A [`UnitError`] that also names the configuration key or flag it came from.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid value for `{key}`: {source}")]
pub struct KeyedUnitError {
    /// The key or flag, e.g. `delay.jitter` or `--jitter`.
    pub key: String,
    /// What was wrong with the value.
    #[source]
    pub source: UnitError,
}

/// Parse `text` as a `T`, naming `key` in the error (for flags and other non-serde inputs).
pub fn parse_for_key<T: FromStr<Err = UnitError>>(
    key: &str,
    text: &str,
) -> Result<T, KeyedUnitError> {
    text.parse().map_err(|source| KeyedUnitError {
        key: key.to_owned(),
        source,
    })
}

/// Split `12.5ms` into `(12.5, "ms")`.
fn split_number(text: &str) -> Option<(f64, &str)> {
    let text = text.trim();
    let end = text
        .char_indices()
        .find(|&(_, c)| !(c.is_ascii_digit() || c == '.' || c == '-' || c == '+'))
        .map_or(text.len(), |(i, _)| i);
    let (number, unit) = text.split_at(end);
    let value: f64 = number.parse().ok()?;
    value.is_finite().then_some((value, unit.trim()))
}

// ---------------------------------------------------------------------------------------------

/// A non-negative span of time written with a unit: `250ns`, `10us`, `1.5ms`, `2s`.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Span(u64);

impl Span {
    /// Zero.
    pub const ZERO: Span = Span(0);
    const EXPECTED: &'static str =
        "a non-negative duration with a unit: ns, us, ms or s (e.g. \"10ms\", \"1.5us\")";

    /// From nanoseconds.
    pub const fn from_nanos(ns: u64) -> Self {
        Span(ns)
    }
    /// From milliseconds.
    pub const fn from_millis(ms: u64) -> Self {
        Span(ms.saturating_mul(1_000_000))
    }
    /// From microseconds.
    pub const fn from_micros(us: u64) -> Self {
        Span(us.saturating_mul(1_000))
    }
    /// Nanoseconds.
    pub const fn as_nanos(self) -> u64 {
        self.0
    }
    /// Nanoseconds as a float.
    pub fn as_nanos_f64(self) -> f64 {
        self.0 as f64
    }
    /// As a signed [`TimeDelta`] (saturating).
    pub fn as_delta(self) -> TimeDelta {
        TimeDelta::from_nanos(i64::try_from(self.0).unwrap_or(i64::MAX))
    }
    /// True when zero.
    pub const fn is_zero(self) -> bool {
        self.0 == 0
    }
}

impl FromStr for Span {
    type Err = UnitError;
    fn from_str(text: &str) -> Result<Self, UnitError> {
        let error = || UnitError {
            value: text.to_owned(),
            expected: Self::EXPECTED,
        };
        let (value, unit) = split_number(text).ok_or_else(error)?;
        let scale = match unit {
            "ns" | "nsec" => 1.0,
            "us" | "usec" | "µs" => 1e3,
            "ms" | "msec" => 1e6,
            "s" | "sec" => 1e9,
            _ => return Err(error()),
        };
        let ns = (value * scale).round();
        if ns < 0.0 || ns > u64::MAX as f64 {
            return Err(error());
        }
        Ok(Span(ns as u64))
    }
}

impl fmt::Display for Span {
    /// The shortest exact form, in the largest unit that divides it: `10ms`, `1500us`, `7ns`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ns = self.0;
        if ns == 0 {
            write!(f, "0us")
        } else if ns.is_multiple_of(1_000_000_000) {
            write!(f, "{}s", ns / 1_000_000_000)
        } else if ns.is_multiple_of(1_000_000) {
            write!(f, "{}ms", ns / 1_000_000)
        } else if ns.is_multiple_of(1_000) {
            write!(f, "{}us", ns / 1_000)
        } else {
            write!(f, "{ns}ns")
        }
    }
}

impl fmt::Debug for Span {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

impl Serialize for Span {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Span {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct SpanVisitor;
        impl Visitor<'_> for SpanVisitor {
            type Value = Span;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(Span::EXPECTED)
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Span, E> {
                v.parse()
                    .map_err(|_| E::invalid_value(de::Unexpected::Str(v), &self))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Span, E> {
                Err(E::invalid_value(de::Unexpected::Signed(v), &self))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Span, E> {
                Err(E::invalid_value(de::Unexpected::Unsigned(v), &self))
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Span, E> {
                Err(E::invalid_value(de::Unexpected::Float(v), &self))
            }
        }
        deserializer.deserialize_any(SpanVisitor)
    }
}

// ---------------------------------------------------------------------------------------------

/// A probability, written `"12.5%"` or as a fraction `0.125`.
#[derive(Clone, Copy, PartialEq, PartialOrd, Default)]
pub struct Probability(f64);

impl Probability {
    /// Never.
    pub const ZERO: Probability = Probability(0.0);
    /// Always.
    pub const ONE: Probability = Probability(1.0);
    const EXPECTED: &'static str =
        "a probability: a percentage from 0% to 100% (e.g. \"5%\") or a fraction from 0 to 1";

    /// From a fraction; `None` outside `[0, 1]` or NaN.
    pub fn new(fraction: f64) -> Option<Self> {
        (0.0..=1.0)
            .contains(&fraction)
            .then_some(Probability(fraction))
    }
    /// From a percentage; `None` outside `[0, 100]`.
    pub fn from_percent(percent: f64) -> Option<Self> {
        Self::new(percent / 100.0)
    }
    /// The fraction in `[0, 1]`.
    pub const fn fraction(self) -> f64 {
        self.0
    }
    /// True when zero.
    pub fn is_zero(self) -> bool {
        self.0 == 0.0
    }
}

impl FromStr for Probability {
    type Err = UnitError;
    fn from_str(text: &str) -> Result<Self, UnitError> {
        let error = || UnitError {
            value: text.to_owned(),
            expected: Self::EXPECTED,
        };
        let (value, unit) = split_number(text).ok_or_else(error)?;
        match unit {
            "%" => Self::from_percent(value),
            "" => Self::new(value),
            _ => None,
        }
        .ok_or_else(error)
    }
}

impl fmt::Display for Probability {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Enough digits for netem's 32-bit resolution, without float noise like 10.000000000002%.
        let percent = self.0 * 100.0;
        let text = format!("{percent:.8}");
        let text = text.trim_end_matches('0').trim_end_matches('.');
        write!(f, "{text}%")
    }
}

impl fmt::Debug for Probability {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

impl Serialize for Probability {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Probability {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct ProbabilityVisitor;
        impl Visitor<'_> for ProbabilityVisitor {
            type Value = Probability;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(Probability::EXPECTED)
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Probability, E> {
                v.parse()
                    .map_err(|_| E::invalid_value(de::Unexpected::Str(v), &self))
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Probability, E> {
                Probability::new(v).ok_or_else(|| E::invalid_value(de::Unexpected::Float(v), &self))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Probability, E> {
                match v {
                    0 => Ok(Probability::ZERO),
                    1 => Ok(Probability::ONE),
                    _ => Err(E::invalid_value(de::Unexpected::Signed(v), &self)),
                }
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Probability, E> {
                self.visit_i64(i64::try_from(v).unwrap_or(i64::MAX))
            }
        }
        deserializer.deserialize_any(ProbabilityVisitor)
    }
}

// ---------------------------------------------------------------------------------------------

/// A data rate in bytes per second, written as `tc` writes rates: `10mbit`, `1250kbps`, `800`.
#[derive(Clone, Copy, PartialEq, PartialOrd)]
pub struct Rate(f64);

impl Rate {
    const EXPECTED: &'static str = "a positive rate: bytes/s as a number, or with a tc unit: \
         bit, kbit, mbit, gbit (bits/s) or bps, kbps, mbps, gbps (BYTES/s, as in tc), \
         binary kibit/kibps etc. (e.g. \"10mbit\", \"1250kbps\")";

    /// From bytes per second; `None` unless positive and finite.
    pub fn from_bytes_per_sec(bytes: f64) -> Option<Self> {
        (bytes.is_finite() && bytes > 0.0).then_some(Rate(bytes))
    }
    /// From bits per second.
    pub fn from_bits_per_sec(bits: f64) -> Option<Self> {
        Self::from_bytes_per_sec(bits / 8.0)
    }
    /// Bytes per second.
    pub const fn bytes_per_sec(self) -> f64 {
        self.0
    }
    /// Bits per second.
    pub fn bits_per_sec(self) -> f64 {
        self.0 * 8.0
    }
}

impl FromStr for Rate {
    type Err = UnitError;
    fn from_str(text: &str) -> Result<Self, UnitError> {
        let error = || UnitError {
            value: text.to_owned(),
            expected: Self::EXPECTED,
        };
        let (value, unit) = split_number(text).ok_or_else(error)?;
        let unit = unit.to_ascii_lowercase();
        let (prefix, bytes) = if let Some(p) = unit.strip_suffix("bps") {
            (p, true)
        } else if let Some(p) = unit.strip_suffix("bit") {
            (p, false)
        } else if unit.is_empty() {
            ("", true)
        } else {
            return Err(error());
        };
        let scale = match prefix {
            "" => 1.0,
            "k" => 1e3,
            "m" => 1e6,
            "g" => 1e9,
            "t" => 1e12,
            "ki" => 1024.0,
            "mi" => 1024.0 * 1024.0,
            "gi" => 1024.0 * 1024.0 * 1024.0,
            _ => return Err(error()),
        };
        let per_sec = value * scale;
        if bytes {
            Rate::from_bytes_per_sec(per_sec)
        } else {
            Rate::from_bits_per_sec(per_sec)
        }
        .ok_or_else(error)
    }
}

impl fmt::Display for Rate {
    /// In bits per second, the unit `tc` prints: `10mbit`, `12345bit`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let bits = (self.0 * 8.0).round();
        if bits >= 1e9 && bits % 1e9 == 0.0 {
            write!(f, "{}gbit", bits / 1e9)
        } else if bits >= 1e6 && bits % 1e6 == 0.0 {
            write!(f, "{}mbit", bits / 1e6)
        } else if bits >= 1e3 && bits % 1e3 == 0.0 {
            write!(f, "{}kbit", bits / 1e3)
        } else {
            write!(f, "{bits}bit")
        }
    }
}

impl fmt::Debug for Rate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

impl Serialize for Rate {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Rate {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct RateVisitor;
        impl Visitor<'_> for RateVisitor {
            type Value = Rate;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(Rate::EXPECTED)
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Rate, E> {
                v.parse()
                    .map_err(|_| E::invalid_value(de::Unexpected::Str(v), &self))
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Rate, E> {
                Rate::from_bytes_per_sec(v)
                    .ok_or_else(|| E::invalid_value(de::Unexpected::Float(v), &self))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Rate, E> {
                Rate::from_bytes_per_sec(v as f64)
                    .ok_or_else(|| E::invalid_value(de::Unexpected::Signed(v), &self))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Rate, E> {
                self.visit_f64(v as f64)
            }
        }
        deserializer.deserialize_any(RateVisitor)
    }
}

/// The JSON Schema of a value read from its text form, with the form as its description.
fn text_schema(name: &'static str, expected: &str) -> schemars::Schema {
    schemars::json_schema!({
        "title": name,
        "type": ["string", "number"],
        "description": expected,
    })
}

impl schemars::JsonSchema for Span {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Span".into()
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        let mut schema = text_schema("Span", Span::EXPECTED);
        schema.insert("type".into(), "string".into());
        schema
    }
}

impl schemars::JsonSchema for Probability {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Probability".into()
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        text_schema("Probability", Probability::EXPECTED)
    }
}

impl schemars::JsonSchema for Rate {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Rate".into()
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        let mut schema = text_schema("Rate", Rate::EXPECTED);
        schema.insert("type".into(), "string".into());
        schema
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_need_a_unit() {
        assert_eq!("10ms".parse::<Span>().unwrap(), Span::from_millis(10));
        assert_eq!("1.5us".parse::<Span>().unwrap(), Span::from_nanos(1500));
        assert_eq!(" 2s ".parse::<Span>().unwrap(), Span::from_millis(2000));
        assert_eq!("250ns".parse::<Span>().unwrap(), Span::from_nanos(250));
        assert!("10".parse::<Span>().is_err());
        assert!("-1ms".parse::<Span>().is_err());
        assert!("10 minutes".parse::<Span>().is_err());
        assert_eq!(Span::from_nanos(1_500_000).to_string(), "1500us");
        assert_eq!(Span::from_millis(10).to_string(), "10ms");
    }

    #[test]
    fn probabilities_accept_percent_and_fraction() {
        assert_eq!("5%".parse::<Probability>().unwrap().fraction(), 0.05);
        assert_eq!("0.25".parse::<Probability>().unwrap().fraction(), 0.25);
        assert!("150%".parse::<Probability>().is_err());
        assert!("5".parse::<Probability>().is_err());
        assert!("5 percent".parse::<Probability>().is_err());
        assert_eq!(Probability::new(0.1).unwrap().to_string(), "10%");
        assert_eq!(Probability::new(0.125).unwrap().to_string(), "12.5%");
    }

    #[test]
    fn rates_follow_tc_conventions() {
        assert_eq!("10mbit".parse::<Rate>().unwrap().bytes_per_sec(), 1.25e6);
        assert_eq!("1250kbps".parse::<Rate>().unwrap().bytes_per_sec(), 1.25e6);
        assert_eq!("800".parse::<Rate>().unwrap().bytes_per_sec(), 800.0);
        assert_eq!("1kibps".parse::<Rate>().unwrap().bytes_per_sec(), 1024.0);
        assert!("0bit".parse::<Rate>().is_err());
        assert!("10 furlongs".parse::<Rate>().is_err());
        assert_eq!(Rate::from_bits_per_sec(10e6).unwrap().to_string(), "10mbit");
    }

    #[test]
    fn keyed_errors_name_the_key_and_the_forms() {
        let e = parse_for_key::<Span>("--jitter", "5").unwrap_err();
        let text = e.to_string();
        assert!(text.contains("--jitter"), "{text}");
        assert!(e.source.expected.contains("ms"), "{text}");
    }
}
