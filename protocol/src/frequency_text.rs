//! The text form of a frequency or rate, `"100Hz"`, `"1kHz"`, `"1.5 kHz"`, and of an angular
//! frequency, `"5rad/s"` or `"0.8Hz"`: like a duration, every frequency a person writes
//! carries its unit (an angular frequency without one invites a factor-of-2π mistake). One
//! parser and one formatter for each, beside [`crate::duration_text`].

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

/// What an angular frequency must look like, for error messages.
pub const ANGULAR_FREQUENCY_EXPECTED: &str = "an angular frequency with a unit: rad/s, or Hz, kHz or MHz for 2π rad/s per hertz \
     (e.g. \"5rad/s\", \"0.8Hz\")";

/// Why a string is not an angular frequency.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{input:?} is not {}", ANGULAR_FREQUENCY_EXPECTED)]
pub struct AngularFrequencyParseError {
    /// The text that failed to parse.
    pub input: String,
}

/// Parse an angular frequency such as `"5rad/s"` or `"0.8Hz"` into rad/s (a frequency in
/// hertz is `2π` rad/s per hertz); negative, infinite and unit-less values are refused.
pub fn parse_angular_frequency(text: &str) -> Result<f64, AngularFrequencyParseError> {
    let err = || AngularFrequencyParseError {
        input: text.to_owned(),
    };
    let t = text.trim();
    if let Some(number) = t.strip_suffix("rad/s") {
        let value: f64 = number.trim().parse().map_err(|_| err())?;
        if !value.is_finite() || value < 0.0 {
            return Err(err());
        }
        return Ok(value);
    }
    parse_frequency(t)
        .map(|hz| core::f64::consts::TAU * hz)
        .map_err(|_| err())
}

/// Format an angular frequency in rad/s as `"5rad/s"`, which reads back to the same value.
pub fn format_angular_frequency(rad_per_s: f64) -> String {
    format!("{rad_per_s}rad/s")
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

    #[test]
    fn angular_frequencies_take_rad_per_s_or_hertz() {
        assert_eq!(parse_angular_frequency("5rad/s"), Ok(5.0));
        assert_eq!(parse_angular_frequency(" 2.5 rad/s "), Ok(2.5));
        assert_eq!(parse_angular_frequency("1Hz"), Ok(core::f64::consts::TAU));
        assert_eq!(
            parse_angular_frequency("1kHz"),
            Ok(1e3 * core::f64::consts::TAU)
        );
        for bad in ["5", "rad/s", "-1rad/s", "5 rad", "5rpm", "", "1e400rad/s"] {
            assert!(parse_angular_frequency(bad).is_err(), "{bad:?} accepted");
        }
        for w in [5.0, 0.0, 1.25, 1e-3] {
            assert_eq!(parse_angular_frequency(&format_angular_frequency(w)), Ok(w));
        }
    }
}
