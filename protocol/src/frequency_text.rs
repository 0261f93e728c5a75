//! The text form of a frequency or rate, `"100Hz"`, `"1kHz"`, `"1.5 kHz"`: like a duration,
//! every frequency a person writes carries its unit. One parser and one formatter, beside
//! [`crate::duration_text`].

/// What a frequency must look like, for error messages.
pub const FREQUENCY_EXPECTED: &str =
    "a frequency with a unit: Hz, kHz or MHz (e.g. \"100Hz\", \"1kHz\")";

/// Why a string is not a frequency.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{input:?} is not {}", FREQUENCY_EXPECTED)]
pub struct FrequencyParseError {
    /// The text that failed to parse.
    pub input: String,
}

/// Parse a frequency such as `"100Hz"` into hertz; negative, infinite and unit-less values are
/// refused.
pub fn parse_frequency(text: &str) -> Result<f64, FrequencyParseError> {
    let err = || FrequencyParseError {
        input: text.to_owned(),
    };
    let t = text.trim();
    let split = t.find(|c: char| c.is_ascii_alphabetic()).ok_or_else(err)?;
    let (number, unit) = t.split_at(split);
    let value: f64 = number.trim().parse().map_err(|_| err())?;
    let scale = match unit.trim() {
        "Hz" | "hz" => 1.0,
        "kHz" | "khz" => 1e3,
        "MHz" => 1e6,
        _ => return Err(err()),
    };
    let hz = value * scale;
    if !hz.is_finite() || hz < 0.0 {
        return Err(err());
    }
    Ok(hz)
}

/// Format a frequency in hertz: `"1kHz"` when it is a whole number of kilohertz, else `"80Hz"`,
/// so that the text reads back to the same value.
pub fn format_frequency(hz: f64) -> String {
    if hz >= 1e3 && hz % 1e3 == 0.0 {
        format!("{}kHz", hz / 1e3)
    } else {
        format!("{hz}Hz")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frequencies_parse_with_units_and_round_trip() {
        assert_eq!(parse_frequency("100Hz"), Ok(100.0));
        assert_eq!(parse_frequency("1kHz"), Ok(1000.0));
        assert_eq!(parse_frequency(" 1.5 kHz"), Ok(1500.0));
        assert_eq!(parse_frequency("24.04Hz"), Ok(24.04));
        for bad in ["100", "Hz", "-5Hz", "10 rpm", "", "1e400Hz"] {
            assert!(parse_frequency(bad).is_err(), "{bad:?} accepted");
        }
        for hz in [1000.0, 80.0, 24.04, 2500.0, 1e6] {
            assert_eq!(parse_frequency(&format_frequency(hz)), Ok(hz));
        }
        assert_eq!(format_frequency(1000.0), "1kHz");
        assert_eq!(format_frequency(80.0), "80Hz");
    }
}
