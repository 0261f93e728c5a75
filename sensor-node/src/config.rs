//! The `[sensor]` section of the experiment file.
//!
//! Parsing is strict (unknown keys are errors, every field has a named default); meaning is
//! checked by [`SensorConfig::check`], so that a file that parses but asks for, say, an 80 Hz
//! filter at a 100 Hz sample rate is reported with the field and what was expected.

use serde::{Deserialize, Serialize};

use crate::butterworth::{ButterworthDesign, DesignError};

/// Configuration of the sensor core.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SensorConfig {
    /// Fast sampling and filtering rate (`sample-rate = "1kHz"`, the thesis's; kept in Hz).
    #[schemars(with = "ncs_protocol::unit_serde::FrequencySchema")]
    #[serde(
        rename = "sample-rate",
        default = "default_sample_rate_hz",
        with = "ncs_protocol::unit_serde::hertz"
    )]
    pub sample_rate_hz: f64,
    /// Send period h (`period = "10ms"`, the thesis's; kept in ms); must be a whole number of
    /// samples. In an experiment file it must be the run's period.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(
        rename = "period",
        default = "default_period_ms",
        with = "ncs_protocol::unit_serde::millis_f64"
    )]
    pub period_ms: f64,
    /// Number of raw channels read from the DAQ each sample (thesis: the two axis positions).
    /// In an experiment file the default is the plant's number of outputs.
    #[serde(default = "default_channels")]
    pub channels: usize,
    /// The anti-aliasing / noise filter applied to every channel at the fast rate.
    #[serde(default)]
    pub filter: FilterConfig,
    /// Optional velocity outputs.
    #[serde(default)]
    pub velocity: VelocityConfig,
}

fn default_sample_rate_hz() -> f64 {
    1000.0
}
fn default_period_ms() -> f64 {
    10.0
}
fn default_channels() -> usize {
    2
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            sample_rate_hz: default_sample_rate_hz(),
            period_ms: default_period_ms(),
            channels: default_channels(),
            filter: FilterConfig::default(),
            velocity: VelocityConfig::default(),
        }
    }
}

/// Which filter conditions the raw samples.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum FilterKind {
    /// Butterworth low-pass (the thesis's choice).
    #[default]
    Butterworth,
    /// Pass raw samples through (for tests and for plants that are simulated noise-free).
    None,
}

/// `[sensor.filter]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct FilterConfig {
    /// Filter type.
    #[serde(default)]
    pub kind: FilterKind,
    /// Butterworth order (thesis: 5).
    #[serde(default = "default_filter_order")]
    pub order: usize,
    /// -3 dB frequency (`cutoff = "80Hz"`, the thesis's; kept in Hz).
    #[schemars(with = "ncs_protocol::unit_serde::FrequencySchema")]
    #[serde(
        rename = "cutoff",
        default = "default_cutoff_hz",
        with = "ncs_protocol::unit_serde::hertz"
    )]
    pub cutoff_hz: f64,
}

fn default_filter_order() -> usize {
    5
}
fn default_cutoff_hz() -> f64 {
    80.0
}

impl Default for FilterConfig {
    fn default() -> Self {
        FilterConfig {
            kind: FilterKind::default(),
            order: default_filter_order(),
            cutoff_hz: default_cutoff_hz(),
        }
    }
}

/// `[sensor.velocity]`: velocity by the thesis's filtered differentiator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct VelocityConfig {
    /// Channels (0-based) whose velocity is appended to the outputs, in this order. Empty: none.
    #[serde(default)]
    pub channels: Vec<usize>,
    /// Differentiator filter time constant Tv (`time-constant = "2ms"`, the thesis's; kept in
    /// ms).
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(
        rename = "time-constant",
        default = "default_velocity_time_constant_ms",
        with = "ncs_protocol::unit_serde::millis_f64"
    )]
    pub time_constant_ms: f64,
}

fn default_velocity_time_constant_ms() -> f64 {
    2.0
}

impl Default for VelocityConfig {
    fn default() -> Self {
        VelocityConfig {
            channels: Vec::new(),
            time_constant_ms: default_velocity_time_constant_ms(),
        }
    }
}

/// A semantic problem in a configuration.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// A field has a value outside its domain.
    #[error("invalid {field}: got {value}, expected {expected}")]
    Invalid {
        /// The offending field.
        field: &'static str,
        /// Its value, as a number.
        value: f64,
        /// What would be accepted.
        expected: &'static str,
    },
    /// The filter cannot be designed.
    #[error("invalid [sensor.filter]: {0}")]
    Filter(#[from] DesignError),
}

impl ConfigError {
    pub(crate) fn invalid(field: &'static str, value: f64, expected: &'static str) -> Self {
        ConfigError::Invalid {
            field,
            value,
            expected,
        }
    }
}

impl SensorConfig {
    /// Fast samples per send period (the decimation factor), or why there is no whole number.
    pub fn samples_per_period(&self) -> Result<u64, ConfigError> {
        if !(self.sample_rate_hz.is_finite() && self.sample_rate_hz > 0.0) {
            return Err(ConfigError::invalid(
                "sample-rate",
                self.sample_rate_hz,
                "a positive number",
            ));
        }
        if !(self.period_ms.is_finite() && self.period_ms > 0.0) {
            return Err(ConfigError::invalid(
                "period",
                self.period_ms,
                "a positive number",
            ));
        }
        let ratio = self.sample_rate_hz * self.period_ms / 1e3;
        let whole = ratio.round();
        if whole < 1.0 || (ratio - whole).abs() > 1e-9 * whole || whole > u32::MAX as f64 {
            return Err(ConfigError::invalid(
                "period",
                self.period_ms,
                "a whole, non-zero number of sample periods",
            ));
        }
        Ok(whole as u64)
    }

    /// The filter design this configuration asks for, if any.
    pub fn filter_design(&self) -> Option<ButterworthDesign> {
        match self.filter.kind {
            FilterKind::Butterworth => Some(ButterworthDesign::low_pass(
                self.filter.order,
                self.sample_rate_hz,
                self.filter.cutoff_hz,
            )),
            FilterKind::None => None,
        }
    }

    /// Check everything that parsing cannot.
    pub fn check(&self) -> Result<(), ConfigError> {
        self.samples_per_period()?;
        if self.channels == 0 || self.channels > 1024 {
            return Err(ConfigError::invalid(
                "channels",
                self.channels as f64,
                "between 1 and 1024",
            ));
        }
        if let Some(design) = self.filter_design() {
            design.check()?;
        }
        for (i, &channel) in self.velocity.channels.iter().enumerate() {
            if channel >= self.channels {
                return Err(ConfigError::invalid(
                    "velocity channels",
                    channel as f64,
                    "a channel index below `channels`",
                ));
            }
            if self.velocity.channels[..i].contains(&channel) {
                return Err(ConfigError::invalid(
                    "velocity channels",
                    channel as f64,
                    "each channel at most once",
                ));
            }
        }
        if !(self.velocity.time_constant_ms.is_finite() && self.velocity.time_constant_ms > 0.0) {
            return Err(ConfigError::invalid(
                "velocity time-constant",
                self.velocity.time_constant_ms,
                "a positive number of milliseconds",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_section_gives_the_thesis_defaults() {
        let config: SensorConfig = toml::from_str("").unwrap();
        assert_eq!(config, SensorConfig::default());
        assert_eq!(config.samples_per_period().unwrap(), 10);
        assert_eq!(
            config.filter_design(),
            Some(ButterworthDesign::THESIS_LOW_PASS)
        );
        config.check().unwrap();
    }

    #[test]
    fn full_section_parses() {
        let config: SensorConfig = toml::from_str(
            r#"
            sample-rate = "2kHz"
            period = "5ms"
            channels = 4
            [filter]
            kind = "butterworth"
            order = 3
            cutoff = "100Hz"
            [velocity]
            channels = [0, 1]
            time-constant = "1.5ms"
            "#,
        )
        .unwrap();
        assert_eq!(config.samples_per_period().unwrap(), 10);
        assert_eq!(config.velocity.channels, vec![0, 1]);
        config.check().unwrap();
    }

    #[test]
    fn unknown_keys_are_parse_errors() {
        let error = toml::from_str::<SensorConfig>("cutoff = 80").unwrap_err();
        assert!(
            error.to_string().contains("unknown field `cutoff`"),
            "{error}"
        );
        let error = toml::from_str::<SensorConfig>("[filter]\ncutof-hz = 80").unwrap_err();
        assert!(error.to_string().contains("cutof-hz"), "{error}");
    }

    #[test]
    fn semantic_errors_name_the_field() {
        let mut config = SensorConfig {
            period_ms: 10.5,
            ..SensorConfig::default()
        };
        let error = config.check().unwrap_err();
        assert!(error.to_string().contains("period"), "{error}");

        config = SensorConfig::default();
        config.filter.cutoff_hz = 600.0;
        assert!(matches!(config.check(), Err(ConfigError::Filter(_))));

        config = SensorConfig::default();
        config.velocity.channels = vec![2];
        assert!(config.check().unwrap_err().to_string().contains("velocity"));

        config.velocity.channels = vec![1, 1];
        assert!(config.check().is_err());
    }
}
