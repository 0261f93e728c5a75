//! A discrete PID controller: the baseline an engineer would try first over a network.
//!
//! Parallel form `u = Kp e + I + D` with
//! * the integral by forward Euler, protected against wind-up either by **clamping**
//!   (conditional integration: the integrator stops while the output is saturated and the error
//!   would push it further) or by **back-calculation** (the integrator is pulled back by
//!   `(u_sat − u)/T_t`, Åström & Hägglund);
//! * the derivative on the measurement (no kick on reference steps), low-pass filtered with
//!   time constant `T_f` (backward Euler: `D ← T_f/(T_f+h) D − K_d/(T_f+h) (y − y_prev)`);
//! * output limits.

use serde::{Deserialize, Serialize};

use crate::gpc_ncs::SampleError;
use crate::plan::Plan;
use crate::reference::{Reference, ReferenceError, ReferenceList};

/// Anti-wind-up method.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, tag = "kind")]
pub enum AntiWindup {
    /// Conditional integration.
    #[default]
    Clamping,
    /// Back-calculation with tracking time constant `tracking-time` (s).
    BackCalculation {
        /// `T_t` in seconds; a common choice is `sqrt(T_i T_d)` or `T_i`.
        tracking_time: f64,
    },
    /// No protection (for comparison).
    None,
}

/// PID settings; gains act on the error in the plant's units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PidConfig {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain (per second).
    #[serde(default)]
    pub ki: f64,
    /// Derivative gain (seconds).
    #[serde(default)]
    pub kd: f64,
    /// Derivative filter time constant `T_f` (s).
    #[serde(default = "default_tf")]
    pub derivative_filter: f64,
    /// Lower output limit.
    #[serde(default = "default_u_min")]
    pub u_min: f64,
    /// Upper output limit.
    #[serde(default = "default_u_max")]
    pub u_max: f64,
    /// Anti-wind-up method.
    #[serde(default)]
    pub anti_windup: AntiWindup,
}

fn default_tf() -> f64 {
    0.01
}
fn default_u_min() -> f64 {
    -1.0
}
fn default_u_max() -> f64 {
    1.0
}

/// Why a PID configuration is unusable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PidError {
    /// A gain or limit is not finite, `u_min > u_max`, a time constant is not positive, or the
    /// period is not positive.
    #[error("PID parameters must be finite, u-min <= u-max, time constants and period > 0")]
    Parameters,
}

/// One PID channel.
#[derive(Clone, Debug)]
pub struct Pid {
    config: PidConfig,
    h: f64,
    integral: f64,
    derivative: f64,
    prev_y: Option<f64>,
}

impl Pid {
    /// A PID with period `h` seconds.
    pub fn new(config: PidConfig, h: f64) -> Result<Self, PidError> {
        let c = &config;
        let finite = [c.kp, c.ki, c.kd, c.u_min, c.u_max]
            .iter()
            .all(|v| v.is_finite());
        let tt_ok = match c.anti_windup {
            AntiWindup::BackCalculation { tracking_time } => {
                tracking_time.is_finite() && tracking_time > 0.0
            }
            _ => true,
        };
        if !finite
            || c.u_min > c.u_max
            || c.derivative_filter.is_nan()
            || c.derivative_filter < 0.0
            || !tt_ok
            || h.is_nan()
            || h <= 0.0
            || !h.is_finite()
        {
            return Err(PidError::Parameters);
        }
        Ok(Self {
            config,
            h,
            integral: 0.0,
            derivative: 0.0,
            prev_y: None,
        })
    }

    /// Forgets the state.
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.derivative = 0.0;
        self.prev_y = None;
    }

    /// The integrator state.
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// One step with reference `r` and measurement `y`; returns the limited output. Non-finite
    /// inputs leave the state untouched and return the last integrator value, limited.
    pub fn update(&mut self, r: f64, y: f64) -> f64 {
        let c = &self.config;
        if !r.is_finite() || !y.is_finite() {
            return self.integral.clamp(c.u_min, c.u_max);
        }
        let e = r - y;
        let tf = c.derivative_filter;
        if let Some(prev) = self.prev_y {
            self.derivative = (tf * self.derivative - c.kd * (y - prev)) / (tf + self.h);
        }
        self.prev_y = Some(y);
        let unsat = c.kp * e + self.integral + self.derivative;
        let u = unsat.clamp(c.u_min, c.u_max);
        match c.anti_windup {
            AntiWindup::None => self.integral += c.ki * self.h * e,
            AntiWindup::Clamping => {
                let pushing_out = (unsat > c.u_max && e > 0.0) || (unsat < c.u_min && e < 0.0);
                if !pushing_out {
                    self.integral += c.ki * self.h * e;
                }
            }
            AntiWindup::BackCalculation { tracking_time } => {
                self.integral += c.ki * self.h * e + self.h / tracking_time * (u - unsat);
            }
        }
        u
    }
}

/// The `pid` strategy's settings: one PID per output/input pair, in physical units (error in
/// the output's unit, output in the input's unit).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PidControllerConfig {
    /// One PID for every channel, or one per channel.
    pub pid: Vec<PidConfig>,
    /// References: one for all outputs, or one per output.
    #[serde(default)]
    pub reference: ReferenceList,
    /// Number of channels (outputs = inputs).
    #[serde(default = "default_channels")]
    pub channels: usize,
}

fn default_channels() -> usize {
    2
}

/// Why a `pid` controller could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PidControllerError {
    /// A PID's parameters.
    #[error("pid: {0}")]
    Pid(#[from] PidError),
    /// The references.
    #[error("reference: {0}")]
    Reference(#[from] ReferenceError),
    /// `pid` lists neither one nor `channels` entries, or `channels` is 0.
    #[error("pid has {got} entries for {want} channels")]
    Channels {
        /// Entries given.
        got: usize,
        /// Channels.
        want: usize,
    },
}

/// The remote PID baseline as a controller core: the newest sample (by index) is the
/// measurement, one PID per channel, only `u(k)` is sent.
#[derive(Debug)]
pub struct PidController {
    pids: Vec<Pid>,
    references: Vec<Reference>,
    newest_index: i64,
    newest: Vec<f64>,
    last_tick: Option<i64>,
    out: Vec<f64>,
}

impl PidController {
    /// A controller with period `h` seconds.
    pub fn new(config: &PidControllerConfig, h: f64) -> Result<Self, PidControllerError> {
        let n = config.channels;
        let list: Vec<PidConfig> = match config.pid.len() {
            1 if n > 0 => vec![config.pid[0].clone(); n],
            len if len == n && n > 0 => config.pid.clone(),
            len => return Err(PidControllerError::Channels { got: len, want: n }),
        };
        let pids = list
            .into_iter()
            .map(|c| Pid::new(c, h))
            .collect::<Result<Vec<_>, _>>()?;
        let references = config.reference.build(n)?;
        Ok(Self {
            pids,
            references,
            newest_index: -1,
            newest: vec![0.0; n],
            last_tick: None,
            out: vec![0.0; n],
        })
    }

    /// A sensor sample; only the newest by index is kept.
    pub fn on_sensor(&mut self, k_sample: u64, outputs: &[f64]) -> Result<(), SampleError> {
        if outputs.len() != self.newest.len() {
            return Err(SampleError::Width {
                got: outputs.len(),
                want: self.newest.len(),
            });
        }
        if outputs.iter().any(|v| !v.is_finite()) {
            return Err(SampleError::NonFinite);
        }
        let k = i64::try_from(k_sample).map_err(|_| SampleError::Future(k_sample))?;
        if self.last_tick.is_some_and(|last| k > last + 1) {
            return Err(SampleError::Future(k_sample));
        }
        if k <= self.newest_index {
            return Err(SampleError::Stale(k_sample));
        }
        self.newest_index = k;
        self.newest.copy_from_slice(outputs);
        Ok(())
    }

    /// `u(k)` from the newest measurement (a one-step plan), `None` if `k` did not advance.
    pub fn tick(&mut self, k: u64) -> Option<Plan<'_>> {
        let k_i = i64::try_from(k).ok()?;
        if self.last_tick.is_some_and(|last| k_i <= last) {
            return None;
        }
        self.last_tick = Some(k_i);
        for (i, pid) in self.pids.iter_mut().enumerate() {
            self.out[i] = pid.update(self.references[i].value(k_i), self.newest[i]);
        }
        if self.out.iter().any(|v| !v.is_finite()) {
            return None;
        }
        Some(Plan {
            computed_at: k,
            first_step: k,
            m: self.out.len(),
            inputs: &self.out,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// First-order plant `y(k+1) = 0.95 y(k) + 0.05 u(k)` (unit DC gain).
    fn run(cfg: PidConfig, r: impl Fn(usize) -> f64, n: usize) -> (Vec<f64>, Vec<f64>) {
        let mut pid = Pid::new(cfg, 0.01).unwrap();
        let (mut y, mut ys, mut us) = (0.0, Vec::new(), Vec::new());
        for k in 0..n {
            let u = pid.update(r(k), y);
            ys.push(y);
            us.push(u);
            y = 0.95 * y + 0.05 * u;
        }
        (ys, us)
    }

    fn cfg(anti_windup: AntiWindup) -> PidConfig {
        PidConfig {
            kp: 2.0,
            ki: 20.0,
            kd: 0.0,
            derivative_filter: 0.01,
            u_min: -1.0,
            u_max: 1.0,
            anti_windup,
        }
    }

    #[test]
    fn integral_action_removes_steady_state_error() {
        let (ys, us) = run(cfg(AntiWindup::Clamping), |_| 0.5, 2000);
        assert!((ys[1999] - 0.5).abs() < 1e-6);
        assert!(us.iter().all(|u| u.abs() <= 1.0));
    }

    #[test]
    fn anti_windup_limits_overshoot_after_saturation() {
        // Reference 0.9 needs u = 0.9, close to the limit: the start saturates.
        let overshoot = |aw| {
            let (ys, _) = run(cfg(aw), |_| 0.9, 3000);
            ys.iter().copied().fold(f64::MIN, f64::max) - 0.9
        };
        let none = overshoot(AntiWindup::None);
        let clamp = overshoot(AntiWindup::Clamping);
        let back = overshoot(AntiWindup::BackCalculation {
            tracking_time: 0.05,
        });
        assert!(none > 0.05, "windup overshoot {none}");
        assert!(
            clamp < none / 2.0 && back < none / 2.0,
            "none {none} clamp {clamp} back {back}"
        );
    }

    #[test]
    fn derivative_is_filtered_and_on_measurement() {
        let mut pid = Pid::new(
            PidConfig {
                kp: 0.0,
                ki: 0.0,
                kd: 1.0,
                derivative_filter: 0.04,
                ..cfg(AntiWindup::None)
            },
            0.01,
        )
        .unwrap();
        assert_eq!(pid.update(1.0, 0.0), 0.0); // reference step: no kick
        // Measurement step of 0.01: raw derivative −1.0, filtered −kd·Δy/(Tf + h) = −0.2.
        let u = pid.update(1.0, 0.01);
        assert!((u + 0.2).abs() < 1e-12, "{u}");
        let u2 = pid.update(1.0, 0.01);
        assert!((u2 + 0.2 * 0.8).abs() < 1e-12, "{u2}");
        assert!(
            Pid::new(
                PidConfig {
                    u_min: 1.0,
                    u_max: 0.0,
                    ..cfg(AntiWindup::None)
                },
                0.01
            )
            .is_err()
        );
        assert_eq!(pid.update(f64::NAN, 0.0), 0.0);
    }

    #[test]
    fn remote_pid_core_tracks_a_step_and_drops_bad_samples() {
        let text = "channels = 1\nreference = { kind = \"step\", at = 10, after = 0.5 }\n[[pid]]\nkp = 2.0\nki = 20.0\n";
        let config: PidControllerConfig = toml::from_str(text).unwrap();
        let mut ctrl = PidController::new(&config, 0.01).unwrap();
        let mut y = 0.0;
        for k in 0..1500u64 {
            ctrl.on_sensor(k, &[y]).unwrap();
            let u = ctrl.tick(k).unwrap().inputs[0];
            y = 0.95 * y + 0.05 * u;
        }
        assert!((y - 0.5).abs() < 1e-6);
        assert_eq!(ctrl.on_sensor(3, &[0.0]), Err(SampleError::Stale(3)));
        assert_eq!(
            ctrl.on_sensor(1500, &[f64::NAN]),
            Err(SampleError::NonFinite)
        );
        assert_eq!(ctrl.on_sensor(3000, &[0.0]), Err(SampleError::Future(3000)));
        assert!(ctrl.tick(1499).is_none());
        let bad = PidControllerConfig {
            pid: vec![cfg(AntiWindup::None); 3],
            ..config
        };
        assert!(matches!(
            PidController::new(&bad, 0.01),
            Err(PidControllerError::Channels { got: 3, want: 1 })
        ));
    }
}
