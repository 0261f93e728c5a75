//! The text form of a duration, `"10ms"`, `"1.5 s"`, `"250us"`, `"10min"`: every duration a
//! person writes (experiment files, command-line flags) carries its unit, and a bare number of
//! nanoseconds is refused, because it invites factor-of-a-million mistakes.
//!
//! One parser and one formatter for the whole workspace, here beside [`TimeDelta`], so that the
//! experiment schema and the cores that read a duration of their own agree on the forms.

use crate::time::TimeDelta;

/// What a duration must look like, for error messages.
pub const DURATION_EXPECTED: &str =
    "a duration with a unit: ns, us, ms, s or min (e.g. \"10ms\", \"1.5s\")";

/// Why a string is not a duration.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{input:?} is not {}", DURATION_EXPECTED)]
pub struct DurationParseError {
    /// The text that failed to parse.
    pub input: String,
}

/// Parse a duration such as `"10ms"`. Negative durations are refused here; sections that accept
/// them (clock offsets) use [`parse_signed_duration`].
pub fn parse_duration(text: &str) -> Result<TimeDelta, DurationParseError> {
    let d = parse_signed_duration(text)?;
    if d.as_nanos() < 0 {
        return Err(DurationParseError {
            input: text.to_owned(),
        });
    }
    Ok(d)
}

/// Parse a duration that may be negative, such as `"-5ms"`.
pub fn parse_signed_duration(text: &str) -> Result<TimeDelta, DurationParseError> {
    let err = || DurationParseError {
        input: text.to_owned(),
    };
    let t = text.trim();
    let split = t
        .find(|c: char| c.is_ascii_alphabetic() || c == 'µ')
        .ok_or_else(err)?;
    let (number, unit) = t.split_at(split);
    let value: f64 = number.trim().parse().map_err(|_| err())?;
    let scale = match unit.trim() {
        "ns" => 1.0,
        "us" | "µs" => 1e3,
        "ms" => 1e6,
        "s" => 1e9,
        "min" => 60e9,
        _ => return Err(err()),
    };
    let ns = value * scale;
    if !ns.is_finite() || ns.abs() > 9.0e18 {
        return Err(err());
    }
    Ok(TimeDelta::from_nanos(ns.round() as i64))
}

/// Format a duration with the largest unit that keeps it an integer, so that a resolved config
/// reads back to the same value.
pub fn format_duration(d: TimeDelta) -> String {
    let ns = d.as_nanos();
    if ns == 0 {
        return "0s".to_owned();
    }
    for (unit, scale) in [
        ("min", 60_000_000_000),
        ("s", 1_000_000_000),
        ("ms", 1_000_000),
        ("us", 1_000),
    ] {
        if ns % scale == 0 {
            return format!("{}{unit}", ns / scale);
        }
    }
    format!("{ns}ns")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_parse_with_units_and_round_trip() {
        assert_eq!(
            parse_duration("6s").ok(),
            Some(TimeDelta::from_millis(6000))
        );
        assert_eq!(
            parse_duration(" 1500 ms").ok(),
            Some(TimeDelta::from_millis(1500))
        );
        assert_eq!(parse_duration("6").ok(), None);
        assert_eq!(parse_duration("-1s").ok(), None);
        assert_eq!(parse_duration("6 hours").ok(), None);
        assert_eq!(format_duration(TimeDelta::from_millis(1500)), "1500ms");
        assert_eq!(format_duration(TimeDelta::from_millis(6000)), "6s");
    }
}
