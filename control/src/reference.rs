//! Reference trajectories (thesis §3.2, (3.24)–(3.27)).
//!
//! The manipulator follows quintic segments between waypoints: position, velocity and
//! acceleration are matched at both ends, so the commanded motion is smooth enough for a valve
//! and cylinder. The predictor needs `r(k+H1 … k+H2)`, so references are functions of the step
//! index, evaluated ahead of time. Segments are solved in *local* time `t = k − k_s`: the
//! thesis's absolute-time form (3.27) is the same polynomial but its matrix has a condition
//! number near 10¹⁵ already at `k_s = 50`.
//!
//! Sine, square and step references are here too for the other experiments. All references are
//! in the plant's physical units (mm); the controller scales them.

use nalgebra::{DMatrix, DVector};
use ncs_protocol::time::TimeDelta;
use ncs_protocol::unit_serde::delta;
use serde::{Deserialize, Serialize};

/// Why a reference could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ReferenceError {
    /// A segment ends before it starts, or overlaps the previous one.
    #[error("segment [{start}, {end}] is empty or overlaps the previous segment")]
    Segment {
        /// Start step.
        start: i64,
        /// End step.
        end: i64,
    },
    /// The boundary-condition system (3.27) is singular.
    #[error("quintic boundary conditions are singular")]
    Singular,
    /// A parameter is not finite or a period is not positive.
    #[error("reference parameter {0} must be finite (and periods positive)")]
    Parameter(&'static str),
    /// The number of per-output references does not match the outputs.
    #[error("{got} references for {want} outputs")]
    Count {
        /// References given.
        got: usize,
        /// Outputs.
        want: usize,
    },
}

/// Position, velocity (per step) and acceleration (per step²) at a segment end.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Boundary {
    /// Position.
    pub pos: f64,
    /// Velocity per step.
    pub vel: f64,
    /// Acceleration per step².
    pub acc: f64,
}

impl Boundary {
    /// At rest at `pos`.
    pub fn rest(pos: f64) -> Self {
        Self {
            pos,
            vel: 0.0,
            acc: 0.0,
        }
    }
}

/// Solves (3.27) for `d1 … d6` (`r = d1 k⁵ + … + d6`) at the ends `ks`, `ke` by Gaussian
/// elimination (LU). With `ks = 0` this is the local-time form.
pub fn quintic_coefficients(
    ks: f64,
    ke: f64,
    start: Boundary,
    end: Boundary,
) -> Result<[f64; 6], ReferenceError> {
    let rows = |k: f64| {
        [
            [k.powi(5), k.powi(4), k.powi(3), k * k, k, 1.0],
            [
                5.0 * k.powi(4),
                4.0 * k.powi(3),
                3.0 * k * k,
                2.0 * k,
                1.0,
                0.0,
            ],
            [20.0 * k.powi(3), 12.0 * k * k, 6.0 * k, 2.0, 0.0, 0.0],
        ]
    };
    let (rs, re) = (rows(ks), rows(ke));
    let m = DMatrix::from_fn(6, 6, |i, j| if i < 3 { rs[i][j] } else { re[i - 3][j] });
    let b =
        DVector::from_column_slice(&[start.pos, start.vel, start.acc, end.pos, end.vel, end.acc]);
    let d = m.lu().solve(&b).ok_or(ReferenceError::Singular)?;
    if d.iter().any(|v| !v.is_finite()) {
        return Err(ReferenceError::Singular);
    }
    Ok([d[0], d[1], d[2], d[3], d[4], d[5]])
}

/// One quintic segment on `[k_start, k_end]`, stored in local time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quintic {
    k_start: i64,
    k_end: i64,
    d: [f64; 6],
}

impl Quintic {
    /// The segment meeting `start` at `k_start` and `end` at `k_end`.
    pub fn new(
        k_start: i64,
        k_end: i64,
        start: Boundary,
        end: Boundary,
    ) -> Result<Self, ReferenceError> {
        if k_end <= k_start {
            return Err(ReferenceError::Segment {
                start: k_start,
                end: k_end,
            });
        }
        let d = quintic_coefficients(0.0, (k_end - k_start) as f64, start, end)?;
        Ok(Self { k_start, k_end, d })
    }

    /// Rest-to-rest move from `from` to `to`.
    pub fn rest_to_rest(
        k_start: i64,
        k_end: i64,
        from: f64,
        to: f64,
    ) -> Result<Self, ReferenceError> {
        Self::new(k_start, k_end, Boundary::rest(from), Boundary::rest(to))
    }

    /// Local-time coefficients `d1 … d6`.
    pub fn coefficients(&self) -> [f64; 6] {
        self.d
    }

    /// Start step.
    pub fn k_start(&self) -> i64 {
        self.k_start
    }

    /// End step.
    pub fn k_end(&self) -> i64 {
        self.k_end
    }

    /// `r(k)` (the polynomial, also outside the segment).
    pub fn position(&self, k: f64) -> f64 {
        let t = k - self.k_start as f64;
        let d = &self.d;
        ((((d[0] * t + d[1]) * t + d[2]) * t + d[3]) * t + d[4]) * t + d[5]
    }

    /// `ṙ(k)` per step (3.25).
    pub fn velocity(&self, k: f64) -> f64 {
        let t = k - self.k_start as f64;
        let d = &self.d;
        (((5.0 * d[0] * t + 4.0 * d[1]) * t + 3.0 * d[2]) * t + 2.0 * d[3]) * t + d[4]
    }

    /// `r̈(k)` per step² (3.26).
    pub fn acceleration(&self, k: f64) -> f64 {
        let t = k - self.k_start as f64;
        let d = &self.d;
        ((20.0 * d[0] * t + 12.0 * d[1]) * t + 6.0 * d[2]) * t + 2.0 * d[3]
    }
}

/// A chain of quintic segments: `initial` before the first, each segment on its interval, and
/// the previous segment's end position between segments.
#[derive(Clone, Debug, PartialEq)]
pub struct QuinticPath {
    initial: f64,
    segments: Vec<Quintic>,
}

impl QuinticPath {
    /// Rest-to-rest moves `(k_start, k_end, target)` from `initial`, in increasing time.
    pub fn rest_to_rest(initial: f64, moves: &[(i64, i64, f64)]) -> Result<Self, ReferenceError> {
        let mut from = initial;
        let mut last_end = i64::MIN;
        let mut segments = Vec::with_capacity(moves.len());
        for &(ks, ke, to) in moves {
            if ks < last_end || !to.is_finite() {
                return Err(ReferenceError::Segment { start: ks, end: ke });
            }
            segments.push(Quintic::rest_to_rest(ks, ke, from, to)?);
            from = to;
            last_end = ke;
        }
        Ok(Self { initial, segments })
    }

    /// The default for the experiments (this project's: the thesis gives no segment list for its
    /// §3.3.1–3.3.4 runs): 0 until step
    /// `first`, then `moves` moves alternating `+amplitude` and `−amplitude`, each `duration`
    /// steps long, separated by `dwell` steps at rest.
    pub fn alternating(
        amplitude: f64,
        first: i64,
        duration: i64,
        dwell: i64,
        moves: usize,
    ) -> Result<Self, ReferenceError> {
        let list: Vec<(i64, i64, f64)> = (0..moves)
            .map(|i| {
                let ks = first + i as i64 * (duration + dwell);
                (
                    ks,
                    ks + duration,
                    if i % 2 == 0 { amplitude } else { -amplitude },
                )
            })
            .collect();
        Self::rest_to_rest(0.0, &list)
    }

    /// `r(k)`.
    pub fn value(&self, k: i64) -> f64 {
        // Segments are few (a handful per run); a linear scan from the end is fastest.
        match self.segments.iter().rev().find(|s| s.k_start <= k) {
            None => self.initial,
            Some(s) if k <= s.k_end => s.position(k as f64),
            Some(s) => s.position(s.k_end as f64),
        }
    }
}

/// One output's reference.
#[derive(Clone, Debug, PartialEq)]
pub enum Reference {
    /// A constant.
    Constant(f64),
    /// `before` until step `at`, `after` from `at` on.
    Step {
        /// First step at the new value.
        at: i64,
        /// Value before.
        before: f64,
        /// Value from `at`.
        after: f64,
    },
    /// `offset + amplitude·sin(2π k/period + phase)`.
    Sine {
        /// Amplitude.
        amplitude: f64,
        /// Period in steps.
        period: f64,
        /// Phase in radians.
        phase: f64,
        /// Offset.
        offset: f64,
    },
    /// `offset ± amplitude`, `+` for the first half of each period (starting at step 0).
    Square {
        /// Amplitude.
        amplitude: f64,
        /// Period in steps.
        period: f64,
        /// Offset.
        offset: f64,
    },
    /// Quintic segments.
    Quintic(QuinticPath),
}

impl Reference {
    /// `r(k)`.
    pub fn value(&self, k: i64) -> f64 {
        match self {
            Self::Constant(c) => *c,
            Self::Step { at, before, after } => {
                if k >= *at {
                    *after
                } else {
                    *before
                }
            }
            Self::Sine {
                amplitude,
                period,
                phase,
                offset,
            } => offset + amplitude * (std::f64::consts::TAU * k as f64 / period + phase).sin(),
            Self::Square {
                amplitude,
                period,
                offset,
            } => {
                let phase = (k as f64).rem_euclid(*period);
                if phase < period / 2.0 {
                    offset + amplitude
                } else {
                    offset - amplitude
                }
            }
            Self::Quintic(path) => path.value(k),
        }
    }
}

/// The constant references of the operator's set-points `values`, one per output of a law
/// with `outputs` outputs, or the refusal (another count, a value that is not finite): the
/// check every law's `handle_set_reference` makes before it changes anything.
pub fn set_points(values: &[f64], outputs: usize) -> Result<Vec<Reference>, String> {
    if values.len() != outputs {
        return Err(format!(
            "{} set-points for {outputs} outputs: expected one per output",
            values.len()
        ));
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(format!(
            "set-point {i} is {}: expected a finite value",
            values[i]
        ));
    }
    Ok(values.iter().map(|&v| Reference::Constant(v)).collect())
}

/// A reference as written in the experiment file. Every instant and length is a time with its
/// unit (`at = "1s"`, `period = "6.28s"`); the controller turns it into steps of the run's
/// period `h` when it builds the reference: an instant `t` is the first step `k` with
/// `k h >= t` (as for `[[controller.switch]]`), a period is `T / h` steps (not rounded). There
/// is no step-count form, so a file describes the same trajectory at any period.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, tag = "kind")]
pub enum ReferenceConfig {
    /// The default experiment reference: ±`amplitude` rest-to-rest moves (this project's choice).
    Alternating {
        /// Move amplitude (mm).
        #[serde(default = "default_amplitude")]
        amplitude: f64,
        /// Start of the first move.
        #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
        #[serde(default = "default_first", with = "delta")]
        first: TimeDelta,
        /// Length of each move.
        #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
        #[serde(default = "default_duration", with = "delta")]
        duration: TimeDelta,
        /// Rest between moves.
        #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
        #[serde(default = "default_dwell", with = "delta")]
        dwell: TimeDelta,
        /// Number of moves.
        #[serde(default = "default_moves")]
        moves: usize,
    },
    /// Rest-to-rest quintic moves through waypoints.
    Quintic {
        /// Value before the first move.
        #[serde(default)]
        initial: f64,
        /// Moves in increasing time.
        segments: Vec<SegmentConfig>,
    },
    /// See [`Reference::Sine`].
    Sine {
        /// Amplitude.
        amplitude: f64,
        /// Period.
        #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
        #[serde(with = "delta")]
        period: TimeDelta,
        /// Phase in radians.
        #[serde(default)]
        phase: f64,
        /// Offset.
        #[serde(default)]
        offset: f64,
    },
    /// See [`Reference::Square`].
    Square {
        /// Amplitude.
        amplitude: f64,
        /// Period.
        #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
        #[serde(with = "delta")]
        period: TimeDelta,
        /// Offset.
        #[serde(default)]
        offset: f64,
    },
    /// See [`Reference::Step`].
    Step {
        /// When the new value starts (from the run's epoch).
        #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
        #[serde(with = "delta")]
        at: TimeDelta,
        /// Value before.
        #[serde(default)]
        before: f64,
        /// Value after.
        after: f64,
    },
    /// A constant.
    Constant {
        /// The value.
        value: f64,
    },
}

/// One rest-to-rest move.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SegmentConfig {
    /// When the move starts.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(with = "delta")]
    pub start: TimeDelta,
    /// When it ends.
    #[schemars(with = "ncs_protocol::unit_serde::DurationSchema")]
    #[serde(with = "delta")]
    pub end: TimeDelta,
    /// Target value.
    pub to: f64,
}

fn default_amplitude() -> f64 {
    10.0
}
fn default_first() -> TimeDelta {
    TimeDelta::from_millis(500)
}
fn default_duration() -> TimeDelta {
    TimeDelta::from_millis(2000)
}
fn default_dwell() -> TimeDelta {
    TimeDelta::from_millis(1000)
}
fn default_moves() -> usize {
    5
}

/// The first step `k` with `k h >= t`.
fn step_at(t: TimeDelta, period: TimeDelta) -> i64 {
    let (t, h) = (t.as_nanos(), period.as_nanos().max(1));
    t.div_euclid(h) + i64::from(t.rem_euclid(h) != 0)
}

/// `t / h` in steps, not rounded.
fn steps_in(t: TimeDelta, period: TimeDelta) -> f64 {
    t.as_nanos() as f64 / period.as_nanos().max(1) as f64
}

impl Default for ReferenceConfig {
    fn default() -> Self {
        Self::Alternating {
            amplitude: default_amplitude(),
            first: default_first(),
            duration: default_duration(),
            dwell: default_dwell(),
            moves: default_moves(),
        }
    }
}

impl ReferenceConfig {
    /// Builds the reference for a loop with period `period` (times become steps).
    pub fn build(&self, period: TimeDelta) -> Result<Reference, ReferenceError> {
        let finite = |v: f64, name| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(ReferenceError::Parameter(name))
            }
        };
        let period_ok = |p: f64| {
            if p.is_finite() && p > 0.0 {
                Ok(())
            } else {
                Err(ReferenceError::Parameter("period"))
            }
        };
        let h = period;
        Ok(match self {
            Self::Alternating {
                amplitude,
                first,
                duration,
                dwell,
                moves,
            } => {
                finite(*amplitude, "amplitude")?;
                let first = step_at(*first, period);
                // Lengths round up to whole steps, as instants do.
                let (duration, dwell) = (step_at(*duration, period), step_at(*dwell, period));
                Reference::Quintic(QuinticPath::alternating(
                    *amplitude, first, duration, dwell, *moves,
                )?)
            }
            Self::Quintic { initial, segments } => {
                finite(*initial, "initial")?;
                let moves: Vec<_> = segments
                    .iter()
                    .map(|s| (step_at(s.start, period), step_at(s.end, period), s.to))
                    .collect();
                Reference::Quintic(QuinticPath::rest_to_rest(*initial, &moves)?)
            }
            Self::Sine {
                amplitude,
                period,
                phase,
                offset,
            } => {
                finite(*amplitude, "amplitude")?;
                finite(*phase, "phase")?;
                finite(*offset, "offset")?;
                let period = steps_in(*period, h);
                period_ok(period)?;
                Reference::Sine {
                    amplitude: *amplitude,
                    period,
                    phase: *phase,
                    offset: *offset,
                }
            }
            Self::Square {
                amplitude,
                period,
                offset,
            } => {
                finite(*amplitude, "amplitude")?;
                finite(*offset, "offset")?;
                let period = steps_in(*period, h);
                period_ok(period)?;
                Reference::Square {
                    amplitude: *amplitude,
                    period,
                    offset: *offset,
                }
            }
            Self::Step { at, before, after } => {
                finite(*before, "before")?;
                finite(*after, "after")?;
                Reference::Step {
                    at: step_at(*at, period),
                    before: *before,
                    after: *after,
                }
            }
            Self::Constant { value } => {
                finite(*value, "value")?;
                Reference::Constant(*value)
            }
        })
    }
}

/// One reference for all outputs, or one per output.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
#[serde(untagged)]
pub enum ReferenceList {
    /// The same reference on every output.
    All(ReferenceConfig),
    /// One per output.
    PerOutput(Vec<ReferenceConfig>),
}

impl<'de> Deserialize<'de> for ReferenceList {
    /// A table is one reference for every output, an array of tables one per output; the
    /// error inside either names its key (serde's untagged enums say only "did not match") and
    /// the field of the reference it is about ([`reference_from_table`]).
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = ReferenceList;
            fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str(
                    "a reference table with `kind` (one for every output) or an array of them (one per output)",
                )
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                map: A,
            ) -> Result<Self::Value, A::Error> {
                let table =
                    toml::Table::deserialize(serde::de::value::MapAccessDeserializer::new(map))?;
                reference_from_table(table)
                    .map(ReferenceList::All)
                    .map_err(serde::de::Error::custom)
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                seq: A,
            ) -> Result<Self::Value, A::Error> {
                let tables = Vec::<toml::Table>::deserialize(
                    serde::de::value::SeqAccessDeserializer::new(seq),
                )?;
                tables
                    .into_iter()
                    .enumerate()
                    .map(|(i, table)| {
                        reference_from_table(table)
                            .map_err(|e| serde::de::Error::custom(format!("[{i}]: {e}")))
                    })
                    .collect::<Result<Vec<_>, A::Error>>()
                    .map(ReferenceList::PerOutput)
            }
        }
        deserializer.deserialize_any(Visitor)
    }
}

/// Reads one reference table, and when it is refused, says which of its fields the refusal is
/// about: serde reads an internally tagged enum from a buffer, so its errors lose the field.
///
/// The field is found by reading `kind` alone, then with each field alone: a struct's fields
/// are read before the missing ones are looked for, so such a table fails with anything but
/// "missing field" exactly when `kind`, or that field's name or value, is wrong.
fn reference_from_table(table: toml::Table) -> Result<ReferenceConfig, String> {
    let error = match ReferenceConfig::deserialize(toml::Value::Table(table.clone())) {
        Ok(reference) => return Ok(reference),
        Err(error) => error.message().to_owned(),
    };
    let Some(kind) = table.get("kind") else {
        return Err(error);
    };
    let refused = |probe: toml::Table| {
        ReferenceConfig::deserialize(toml::Value::Table(probe))
            .is_err_and(|e| !e.message().starts_with("missing field"))
    };
    let with_kind = |field: Option<(&String, &toml::Value)>| {
        let mut probe = toml::Table::new();
        probe.insert("kind".to_owned(), kind.clone());
        if let Some((key, value)) = field {
            probe.insert(key.clone(), value.clone());
        }
        probe
    };
    if refused(with_kind(None)) {
        return Err(format!("`kind`: {error}"));
    }
    let culprit = table
        .iter()
        .filter(|(key, _)| key.as_str() != "kind")
        .find(|&field| refused(with_kind(Some(field))));
    Err(match culprit {
        Some((key, _)) => format!("`{key}`: {error}"),
        None => error,
    })
}

impl Default for ReferenceList {
    fn default() -> Self {
        Self::All(ReferenceConfig::default())
    }
}

impl ReferenceList {
    /// Builds `p` references for a loop with period `period`.
    pub fn build(&self, p: usize, period: TimeDelta) -> Result<Vec<Reference>, ReferenceError> {
        match self {
            Self::All(one) => {
                let r = one.build(period)?;
                Ok(vec![r; p])
            }
            Self::PerOutput(list) if list.len() == p => {
                list.iter().map(|r| r.build(period)).collect()
            }
            Self::PerOutput(list) => Err(ReferenceError::Count {
                got: list.len(),
                want: p,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b}");
    }

    #[test]
    fn q1_local_time_vector() {
        let q = Quintic::rest_to_rest(0, 200, 0.0, 20.0).unwrap();
        let want = [3.75e-10, -1.875e-7, 2.5e-5, 0.0, 0.0, 0.0];
        for (g, w) in q.coefficients().iter().zip(want) {
            close(*g, w, 1e-20_f64.max(w.abs() * 1e-10));
        }
        for (k, r) in [(50, 2.0703125), (100, 10.0), (150, 17.9296875), (200, 20.0)] {
            close(q.position(k as f64), r, 1e-10);
        }
        // Peak velocity 1.875·D/T at mid-segment: 18.75 mm/s with h = 10 ms.
        close(q.velocity(100.0) / 0.01, 18.75, 1e-9);
        close(q.acceleration(100.0), 0.0, 1e-15);
        // Closed form r0 + D(10s³ − 15s⁴ + 6s⁵).
        let s: f64 = 37.0 / 200.0;
        close(
            q.position(37.0),
            20.0 * (10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5)),
            1e-12,
        );
    }

    #[test]
    fn q1_absolute_time_vector() {
        let d =
            quintic_coefficients(50.0, 250.0, Boundary::rest(0.0), Boundary::rest(20.0)).unwrap();
        let want = [
            3.75e-10,
            -2.8125e-7,
            7.1875e-5,
            -7.03125e-3,
            0.29296875,
            -4.4140625,
        ];
        for (g, w) in d.iter().zip(want) {
            close(*g, w, w.abs() * 1e-6);
        }
        let local = Quintic::rest_to_rest(50, 250, 0.0, 20.0).unwrap();
        for k in [50.0, 100.0, 150.0, 200.0, 250.0] {
            let abs = d.iter().fold(0.0, |acc, c| acc * k + c);
            close(abs, local.position(k), 1e-6);
        }
        close(local.position(100.0), 2.0703125, 1e-12);
    }

    #[test]
    fn q1_moving_start_vector() {
        let q = Quintic::new(
            0,
            100,
            Boundary {
                pos: 1.0,
                vel: 0.05,
                acc: 0.0,
            },
            Boundary::rest(5.0),
        )
        .unwrap();
        let want = [9e-10, -2e-7, 1e-5, 0.0, 0.05, 1.0];
        for (g, w) in q.coefficients().iter().zip(want) {
            close(*g, w, 1e-15);
        }
        close(q.velocity(0.0), 0.05, 1e-15);
        close(q.velocity(100.0), 0.0, 1e-12);
        close(q.acceleration(100.0), 0.0, 1e-12);
    }

    /// The period the step counts of these tests were written for.
    const H: TimeDelta = TimeDelta::from_millis(10);

    #[test]
    fn default_path_matches_regression_setup() {
        let r = ReferenceConfig::default().build(H).unwrap();
        assert_eq!(r.value(0), 0.0);
        assert_eq!(r.value(50), 0.0);
        close(r.value(150), 5.0, 1e-12);
        close(r.value(250), 10.0, 1e-12);
        close(r.value(300), 10.0, 1e-12);
        close(r.value(450), 0.0, 1e-12);
        close(r.value(550), -10.0, 1e-12);
        close(
            r.value(700),
            -10.0
                + 20.0
                    * 0.5
                    * (10.0 * 0.25f64.powi(3) - 15.0 * 0.25f64.powi(4) + 6.0 * 0.25f64.powi(5))
                    * 2.0,
            1e-9,
        );
        close(r.value(1450), 10.0, 1e-12);
        close(r.value(5000), 10.0, 1e-12);
    }

    #[test]
    fn periodic_and_step_references() {
        let sine = ReferenceConfig::Sine {
            amplitude: 2.0,
            period: TimeDelta::from_millis(1000),
            phase: 0.0,
            offset: 1.0,
        }
        .build(H)
        .unwrap();
        close(sine.value(25), 3.0, 1e-12);
        close(sine.value(75), -1.0, 1e-12);
        let sq = ReferenceConfig::Square {
            amplitude: 1.0,
            period: TimeDelta::from_millis(100),
            offset: 0.0,
        }
        .build(H)
        .unwrap();
        assert_eq!(
            (
                sq.value(0),
                sq.value(4),
                sq.value(5),
                sq.value(9),
                sq.value(10)
            ),
            (1.0, 1.0, -1.0, -1.0, 1.0)
        );
        let st = ReferenceConfig::Step {
            at: TimeDelta::from_millis(95),
            before: 0.0,
            after: 3.0,
        }
        .build(H)
        .unwrap();
        assert_eq!((st.value(9), st.value(10)), (0.0, 3.0));
        assert!(
            ReferenceConfig::Sine {
                amplitude: 1.0,
                period: TimeDelta::ZERO,
                phase: 0.0,
                offset: 0.0
            }
            .build(H)
            .is_err()
        );
    }

    #[test]
    fn a_refused_reference_names_its_field() {
        #[derive(Debug, Deserialize)]
        struct File {
            #[allow(dead_code)]
            reference: ReferenceList,
        }
        let error = |text: &str| {
            toml::from_str::<File>(text)
                .unwrap_err()
                .message()
                .to_owned()
        };
        let e = error("[reference]\nkind = \"square\"\namplitude = 1.0\nperiod = \"10 parsecs\"\n");
        assert!(e.starts_with("`period`: invalid value"), "{e}");
        let e = error("[reference]\nkind = \"squar\"\namplitude = 1.0\nperiod = \"1s\"\n");
        assert!(e.starts_with("`kind`: unknown variant `squar`"), "{e}");
        let e = error("[reference]\nkind = \"square\"\nperiod = \"1s\"\n");
        assert!(e.starts_with("missing field `amplitude`"), "{e}");
        let e = error(
            "[[reference]]\nkind = \"constant\"\nvalue = 1.0\n\
             [[reference]]\nkind = \"step\"\nat = \"1s\"\nafter = 2.0\nbefor = 1.0\n",
        );
        assert!(e.starts_with("[1]: `befor`: unknown field"), "{e}");
    }

    #[test]
    fn config_parses_and_rejects_overlaps() {
        let cfg: ReferenceConfig =
            toml::from_str("kind = \"quintic\"\nsegments = [{ start = \"0s\", end = \"100ms\", to = 1.0 }, { start = \"50ms\", end = \"200ms\", to = 0.0 }]").unwrap();
        assert!(matches!(
            cfg.build(H),
            Err(ReferenceError::Segment { start: 5, .. })
        ));
        let cfg: ReferenceConfig =
            toml::from_str("kind = \"alternating\"\namplitude = 5.0").unwrap();
        close(cfg.build(H).unwrap().value(250), 5.0, 1e-12);
        assert!(
            toml::from_str::<ReferenceConfig>("kind = \"constant\"\nvalue = 1.0\nextra = 2")
                .is_err()
        );
        let step: ReferenceConfig =
            toml::from_str("kind = \"step\"\nat = \"1s\"\nafter = 1.0").unwrap();
        let step = step.build(TimeDelta::from_millis(15)).unwrap();
        // 1 s is not a whole number of 15 ms steps: the first tick at or after it is 67.
        assert_eq!((step.value(66), step.value(67)), (0.0, 1.0));
        let bare = toml::from_str::<ReferenceConfig>("kind = \"step\"\nat = 100\nafter = 1.0")
            .unwrap_err()
            .to_string();
        assert!(bare.contains("a duration with a unit"), "{bare}");
    }
}
