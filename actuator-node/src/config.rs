//! The `[actuator]` section of the experiment file.
//!
//! Parsing is strict (unknown keys are errors, every field has a named default), meaning is
//! checked by [`ActuatorConfig::check`]. The defaults are the thesis's behaviour plus the safety
//! this project adds: hold the last value when the buffer runs dry (not in the thesis's
//! §3.1.7, this project's choice: Δu = 0, GPC's own assumption beyond its control horizon), and go
//! to the safe input when no fresh plan has arrived for 100 ms (10 steps at h = 10 ms; the thesis's
//! loop is unstable beyond about 9 steps of round trip anyway, so no plan could still help).
//!
//! `apply` chooses between the two actuators of the thesis and the paper: the thesis's
//! time-driven buffer (`on-tick`, the default) and the paper's event-driven zero-order hold
//! (`on-arrival`, paper §1, Assumption 2), whose delay analysis assumes
//! that an input acts from the instant its packet arrives. See [`ApplyMode`].

use serde::{Deserialize, Serialize};

/// What to apply when the slot for the current step is empty.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum Fallback {
    /// Keep the last applied value (Δu = 0).
    #[default]
    Hold,
    /// Apply zero (the Ch. 4 analysis's assumption beyond the horizon).
    Zero,
    /// Apply the configured safe input.
    Safe,
}

/// When a plan's input reaches the DAQ.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum ApplyMode {
    /// Only at the actuator's ticks: tick `k` applies the newest plan's input for step `k`
    /// (the thesis's buffered, time-driven actuator). A plan that arrives between ticks waits
    /// for the next one, so any delay in `(0, h)` acts as `h`.
    #[default]
    OnTick,
    /// Also at once when a plan that is the newest so far arrives: its input for the current
    /// step is written to the DAQ on arrival (the paper's event-driven zero-order hold), and
    /// the ticks go on as with `on-tick` (a buffered slot for the step, else the fallback,
    /// which should be `hold` for the paper's ZOH). Details in [`crate::actuator`].
    OnArrival,
}

/// Where the controller-to-actuator delay `tau_ca` of a plan is measured from.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum TauCaFrom {
    /// From this actuator's tick for the step the plan was computed at (`epoch + k_c h` plus
    /// the tick offset): `ceil(tau_ca / h)` is then the number of actuator ticks that really
    /// pass before the plan can be applied, whatever the controller's tick offset (thesis
    /// §3.1.4, whose plans are stamped with their sample instant). Before a `Start` (no
    /// schedule) it falls back to `send-time`.
    #[default]
    Tick,
    /// From the send time in the plan's envelope. A controller that ticks after `epoch + k h`
    /// (`controller.tick-offset`) sends late by that offset, which this measure leaves
    /// out: a plan that arrives in the last offset before a tick misses the tick but counts
    /// one step less.
    SendTime,
}

/// Which delivered plans update the measured `tau_ca`.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum TauCaPlans {
    /// Every accepted plan, in arrival order (thesis §3.1.7's buffering loop): the latest
    /// value is that of the plan that arrived last, also when it was overtaken by a newer one.
    #[default]
    Every,
    /// Only a plan newer than every plan before it: overtaken plans, which took the longest,
    /// are not measured, so the delay is under-reported when plans reorder.
    Newest,
}

/// Where the actuator's per-tick report (the applied inputs and `tau_ca`) goes.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum ReportTo {
    /// To the controller, as an `ActuatorReport` of its own over the uplink, with its own
    /// delay and loss.
    #[default]
    Controller,
    /// To the sensor, which relays the newest report for a step before `k` inside sample `k`
    /// (thesis §3.1.4: `tau_ca` is "passed to the co-located sensor node and returned in the
    /// sensor packets"; on the thesis's rig sensor and actuator were one machine, thesis §2.1).
    /// A lost sample then loses the report with it, and nothing else does.
    Sensor,
}

/// Configuration of the actuator core.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ActuatorConfig {
    /// Inputs per step (the thesis's manipulator: 2, one valve current per axis). In an
    /// experiment file the default is the plant's number of inputs.
    #[serde(default = "default_inputs")]
    pub inputs: usize,
    /// Buffer capacity in steps; must cover the longest plan (`Hu_max + 1`).
    #[serde(default = "default_buffer_capacity")]
    pub buffer_capacity: usize,
    /// Behaviour on an empty slot.
    #[serde(default)]
    pub fallback: Fallback,
    /// The safe input, one value per input; empty means all zeros. Must lie within the limits.
    #[serde(default)]
    pub safe_input: Vec<f64>,
    /// Enter the (latched) safe state when no fresh plan has arrived for this long.
    /// Written with its unit (`watchdog = "100ms"`); kept in milliseconds.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(
        rename = "watchdog",
        default = "default_watchdog_ms",
        with = "ncs_protocol::unit_serde::millis_f64"
    )]
    pub watchdog_ms: f64,
    /// Lower input limits, one per input; empty means unbounded.
    #[serde(default)]
    pub input_min: Vec<f64>,
    /// Upper input limits, one per input; empty means unbounded.
    #[serde(default)]
    pub input_max: Vec<f64>,
    /// Largest change of each input from one tick to the next; empty means unlimited.
    #[serde(default)]
    pub max_change_per_tick: Vec<f64>,
    /// Tick this long after `epoch + k h` (below the period, written with its unit, e.g.
    /// `tick-offset = "500us"`; kept in µs; default 0: on the sample grid). With the offset past the controller's send time plus the transit, the plan
    /// computed from sample k is applied from tick k instead of k + 1: the thesis's Ch. 4
    /// timing (τca = 0 on a direct link), up to a fractional input delay `offset / h`.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(
        rename = "tick-offset",
        default,
        with = "ncs_protocol::unit_serde::micros_u64"
    )]
    pub tick_offset_us: u64,
    /// When inputs are applied: `"on-tick"` (default) or `"on-arrival"`.
    #[serde(default)]
    pub apply: ApplyMode,
    /// Where `tau_ca` is measured from: `"tick"` (default) or `"send-time"`.
    #[serde(default)]
    pub tau_ca_from: TauCaFrom,
    /// Which plans are measured: `"every"` (default) or `"newest"`.
    #[serde(default)]
    pub tau_ca_plans: TauCaPlans,
    /// Where the reports go: `"controller"` (default) or `"sensor"` (the thesis's path).
    #[serde(default)]
    pub report_to: ReportTo,
}

fn default_inputs() -> usize {
    2
}
fn default_buffer_capacity() -> usize {
    64
}
fn default_watchdog_ms() -> f64 {
    100.0
}

impl Default for ActuatorConfig {
    fn default() -> Self {
        ActuatorConfig {
            inputs: default_inputs(),
            buffer_capacity: default_buffer_capacity(),
            fallback: Fallback::default(),
            safe_input: Vec::new(),
            watchdog_ms: default_watchdog_ms(),
            input_min: Vec::new(),
            input_max: Vec::new(),
            max_change_per_tick: Vec::new(),
            tick_offset_us: 0,
            apply: ApplyMode::default(),
            tau_ca_from: TauCaFrom::default(),
            tau_ca_plans: TauCaPlans::default(),
            report_to: ReportTo::default(),
        }
    }
}

/// A semantic problem in an `[actuator]` section.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// A field has a value outside its domain.
    #[error("invalid {field}: got {value}, expected {expected}")]
    Invalid {
        /// The offending field.
        field: &'static str,
        /// The value, as a number.
        value: f64,
        /// What would be accepted.
        expected: &'static str,
    },
    /// A per-input list has the wrong length.
    #[error("{field} has {got} values, expected 0 or {inputs} (one per input)")]
    Length {
        /// The offending field.
        field: &'static str,
        /// Its length.
        got: usize,
        /// The number of inputs.
        inputs: usize,
    },
}

fn invalid(field: &'static str, value: f64, expected: &'static str) -> ConfigError {
    ConfigError::Invalid {
        field,
        value,
        expected,
    }
}

impl ActuatorConfig {
    /// `tick-offset` as a duration.
    pub fn tick_offset(&self) -> ncs_protocol::time::TimeDelta {
        ncs_protocol::time::TimeDelta::from_micros(
            i64::try_from(self.tick_offset_us).unwrap_or(i64::MAX),
        )
    }

    /// Check everything that parsing cannot.
    pub fn check(&self) -> Result<(), ConfigError> {
        if self.inputs == 0 || self.inputs > 1024 {
            return Err(invalid("inputs", self.inputs as f64, "between 1 and 1024"));
        }
        if self.buffer_capacity == 0 || self.buffer_capacity > 1 << 16 {
            return Err(invalid(
                "buffer-capacity",
                self.buffer_capacity as f64,
                "between 1 and 65536 steps",
            ));
        }
        if !(self.watchdog_ms.is_finite() && self.watchdog_ms > 0.0) {
            return Err(invalid(
                "watchdog",
                self.watchdog_ms,
                "a positive number of milliseconds",
            ));
        }
        for (field, list) in [
            ("safe-input", &self.safe_input),
            ("input-min", &self.input_min),
            ("input-max", &self.input_max),
            ("max-change-per-tick", &self.max_change_per_tick),
        ] {
            if !list.is_empty() && list.len() != self.inputs {
                return Err(ConfigError::Length {
                    field,
                    got: list.len(),
                    inputs: self.inputs,
                });
            }
        }
        if let Some(&v) = self.safe_input.iter().find(|v| !v.is_finite()) {
            return Err(invalid("safe-input", v, "finite values"));
        }
        if let Some(&v) = self
            .input_min
            .iter()
            .chain(&self.input_max)
            .find(|v| v.is_nan())
        {
            return Err(invalid("input-min/input-max", v, "numbers (inf allowed)"));
        }
        if let Some(&v) = self
            .max_change_per_tick
            .iter()
            .find(|v| v.is_nan() || **v <= 0.0)
        {
            return Err(invalid("max-change-per-tick", v, "positive values"));
        }
        for i in 0..self.inputs {
            let (low, high) = (self.min(i), self.max(i));
            if low > high {
                return Err(invalid("input-min", low, "at most input-max"));
            }
            let safe = self.safe(i);
            if safe < low || safe > high {
                return Err(invalid(
                    "safe-input",
                    safe,
                    "a value within input-min..input-max",
                ));
            }
        }
        Ok(())
    }

    /// Lower limit of input `i`.
    pub fn min(&self, i: usize) -> f64 {
        self.input_min.get(i).copied().unwrap_or(f64::NEG_INFINITY)
    }

    /// Upper limit of input `i`.
    pub fn max(&self, i: usize) -> f64 {
        self.input_max.get(i).copied().unwrap_or(f64::INFINITY)
    }

    /// Rate limit of input `i` (per tick).
    pub fn max_change(&self, i: usize) -> f64 {
        self.max_change_per_tick
            .get(i)
            .copied()
            .unwrap_or(f64::INFINITY)
    }

    /// Safe value of input `i`.
    pub fn safe(&self, i: usize) -> f64 {
        self.safe_input.get(i).copied().unwrap_or(0.0)
    }

    /// The watchdog time in nanoseconds (rounded).
    pub fn watchdog_nanos(&self) -> i64 {
        (self.watchdog_ms * 1e6).round() as i64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_section_gives_defaults() {
        let config: ActuatorConfig = toml::from_str("").unwrap();
        assert_eq!(config, ActuatorConfig::default());
        config.check().unwrap();
        assert_eq!(config.fallback, Fallback::Hold);
        assert_eq!(config.safe(1), 0.0);
        assert_eq!(config.watchdog_nanos(), 100_000_000);
        assert_eq!(config.apply, ApplyMode::OnTick);
    }

    #[test]
    fn full_section_parses() {
        let config: ActuatorConfig = toml::from_str(
            r#"
            inputs = 2
            buffer-capacity = 32
            fallback = "safe"
            safe-input = [0.0, -1.0]
            watchdog = "50ms"
            input-min = [-42.0, -42.0]
            input-max = [42.0, 42.0]
            max-change-per-tick = [5.0, 5.0]
            apply = "on-arrival"
            "#,
        )
        .unwrap();
        config.check().unwrap();
        assert_eq!(config.fallback, Fallback::Safe);
        assert_eq!(config.max(0), 42.0);
        assert_eq!(config.max_change(1), 5.0);
        assert_eq!(config.apply, ApplyMode::OnArrival);
    }

    #[test]
    fn unknown_keys_and_values_are_parse_errors() {
        let error = toml::from_str::<ActuatorConfig>("watchdog-ms = 5").unwrap_err();
        assert!(
            error.to_string().contains("unknown field `watchdog-ms`"),
            "{error}"
        );
        let error = toml::from_str::<ActuatorConfig>("watchdog = 5").unwrap_err();
        assert!(
            error
                .to_string()
                .contains("expected a duration with a unit"),
            "{error}"
        );
        let error = toml::from_str::<ActuatorConfig>("fallback = \"last\"").unwrap_err();
        assert!(error.to_string().contains("last"), "{error}");
        let error = toml::from_str::<ActuatorConfig>("apply = \"on-receipt\"").unwrap_err();
        let message = error.to_string();
        assert!(
            message.contains("on-receipt")
                && message.contains("`on-tick`")
                && message.contains("`on-arrival`"),
            "{message}"
        );
    }

    #[test]
    fn semantic_errors_name_the_field() {
        let base = ActuatorConfig::default();
        let cases = [
            (
                ActuatorConfig {
                    watchdog_ms: 0.0,
                    ..base.clone()
                },
                "watchdog",
            ),
            (
                ActuatorConfig {
                    input_min: vec![1.0],
                    ..base.clone()
                },
                "input-min",
            ),
            (
                ActuatorConfig {
                    input_min: vec![1.0, 1.0],
                    input_max: vec![2.0, 0.0],
                    ..base.clone()
                },
                "input-min",
            ),
            (
                ActuatorConfig {
                    input_min: vec![-1.0, -1.0],
                    input_max: vec![1.0, 1.0],
                    safe_input: vec![0.0, 2.0],
                    ..base.clone()
                },
                "safe-input",
            ),
            (
                ActuatorConfig {
                    safe_input: vec![0.0, f64::NAN],
                    ..base.clone()
                },
                "safe-input",
            ),
            (
                ActuatorConfig {
                    max_change_per_tick: vec![1.0, 0.0],
                    ..base.clone()
                },
                "max-change-per-tick",
            ),
            (
                ActuatorConfig {
                    buffer_capacity: 0,
                    ..base.clone()
                },
                "buffer-capacity",
            ),
        ];
        for (config, field) in cases {
            let error = config.check().unwrap_err();
            assert!(error.to_string().contains(field), "{field}: {error}");
        }
    }
}
