//! `Telemetry`: what a running node shows its monitor, node to the web service.
//!
//! The thesis's web tier (thesis Ch. 6) shows the loop live: each output against its
//! reference, the input, the delays, the losses and the node's health. A node sends one
//! `Telemetry` per window of ticks (50 Hz by default, so a 100 Hz loop has windows of two
//! ticks) to the run supervisor's node id, the web service. A window is sent as a few of its
//! ticks, each a [`TelemetryPoint`] with its own reference time stamp: the window's last tick
//! and the ticks where each output and each input reached its minimum and maximum and each
//! delay its maximum (min/max decimation, so a peak between two windows is never lost). The
//! points are real ticks, not averages.
//!
//! Beside the points, a window may carry the law's state: its run-time parameters (sent when
//! they change and once a second, [`Telemetry::parameters`]), for a supervised law (the servo
//! of thesis Ch. 7) its control mode, reference model output and safety counts
//! ([`Telemetry::supervision`], every window), and the performance attributes of each output's
//! latest completed step of the reference ([`Telemetry::attributes`], when one is measured and
//! once a second): what the thesis's demonstration page shows beside the charts.
//!
//! Telemetry never moves the plant: a receiver only displays it. It travels in the same
//! authenticated envelope as every other kind so that a monitor can tell the run's node from a
//! forger.

use serde::Serialize;

use super::MAX_PARAMETER_NAME_LEN;
use super::limits::{MAX_INPUTS_PER_STEP, MAX_OUTPUTS};
use super::{from_offset, offset_from};
use crate::error::{DecodeError, EncodeError};
use crate::time::{RefTime, TimeDelta};
use crate::wire::body::{check_finite, check_len};
use crate::wire::{BodyReader, MessageKind, emit_body};

/// Most points in one [`Telemetry`].
pub const MAX_POINTS: usize = 16;
/// Longest law name, bytes of UTF-8.
pub const MAX_LAW_LEN: usize = 32;
/// Most parameters in [`Telemetry::parameters`].
pub const MAX_LAW_PARAMETERS: usize = 24;

/// One tick of a telemetry window.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TelemetryPoint {
    /// The tick.
    pub k: u64,
    /// Its time stamp: the tick's deadline, reference time.
    pub at: RefTime,
    /// The newest measurement the node held at the tick, at most [`MAX_OUTPUTS`] (empty when
    /// it had none yet).
    pub y: Vec<f64>,
    /// The reference `r(k)`, at most [`MAX_OUTPUTS`] (empty when the law had none).
    pub r: Vec<f64>,
    /// The input `u(k)` planned at the tick, at most [`MAX_INPUTS_PER_STEP`] (empty when
    /// nothing was sent).
    pub u: Vec<f64>,
    /// The age of the newest measurement at the tick (`tau_sc`).
    pub tau_sc: Option<TimeDelta>,
    /// The newest controller-to-actuator delay reported by then (`tau_ca`).
    pub tau_ca: Option<TimeDelta>,
}

/// The node's health over the run so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct NodeHealth {
    /// 99th percentile of the tick wake-up lateness over the last second, ns.
    pub lateness_p99_ns: u64,
    /// Ticks run after their deadline had passed or skipped, since the start.
    pub deadline_misses: u64,
    /// The clock-sync bound on this node's offset from reference time, ns (`None`: unknown).
    pub sync_bound_ns: Option<u64>,
}

/// One run-time parameter of the law and its current value (its range is the experiment's,
/// known to the receiver).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LawParameter {
    /// The name `set-parameter` takes, at most [`MAX_PARAMETER_NAME_LEN`] bytes.
    pub name: String,
    /// Its value.
    pub value: f64,
}

/// A supervised law's state at the window's last tick (thesis Ch. 7), per output channel.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SupervisionState {
    /// The supervisory mode in force per channel: 0 ALL-OFF, 1 MRFC, 2 MRAFC.
    pub mode: Vec<u8>,
    /// The reference model's output `y_m` per channel.
    pub model: Vec<f64>,
    /// The gains in force per channel: `K_P`, `K_I`, `K_D`.
    pub gains: Vec<[f64; 3]>,
    /// Gain changes and mode switches the safety layer refused so far.
    pub refused: u64,
    /// Fallbacks to the baseline gains so far.
    pub fallbacks: u64,
    /// Whether a fallback is latched now.
    pub latched: bool,
}

/// The performance attributes of one output's latest completed step of the reference (thesis
/// Ch. 7's attribute extractor; times from the step's first tick).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OutputAttributes {
    /// The output.
    pub output: u8,
    /// The tick at which the step began.
    pub step_k: u64,
    /// The reference after the step.
    pub target: f64,
    /// Time to 95 % of the final value, s.
    pub rise_time_s: f64,
    /// Time after which the output stays within ±2 % of its final value, s.
    pub settling_time_s: f64,
    /// (first peak − final value) / final value, of the normalised step.
    pub overshoot: f64,
    /// (final value − reference) / step, of the normalised step.
    pub offset: f64,
    /// Time of the first peak, s (`None`: no peak above the final value).
    pub peak_time_s: Option<f64>,
}

impl OutputAttributes {
    fn values(&self) -> [f64; 5] {
        [
            self.target,
            self.rise_time_s,
            self.settling_time_s,
            self.overshoot,
            self.offset,
        ]
    }
}

/// One window of a node's telemetry.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Telemetry {
    /// The run's epoch (step 0), reference time.
    pub epoch: RefTime,
    /// The law that ran the window's last tick, at most [`MAX_LAW_LEN`] bytes.
    pub law: String,
    /// The window's points in tick order, 1 to [`MAX_POINTS`].
    pub points: Vec<TelemetryPoint>,
    /// Sensor samples the node never got, among the indices up to the newest it got.
    pub samples_lost: u64,
    /// Plans the actuator reports it never got, among those sent up to its newest.
    pub plans_lost: u64,
    /// The node's health.
    pub health: NodeHealth,
    /// Telemetry the node dropped so far: ticks its telemetry queue had no room for plus
    /// windows its socket could not take at once.
    pub dropped: u64,
    /// The law's run-time parameters, at most [`MAX_LAW_PARAMETERS`] (`None`: not in this
    /// window; they come when they change and once a second).
    pub parameters: Option<Vec<LawParameter>>,
    /// A supervised law's state (`None`: the law has no supervision).
    pub supervision: Option<SupervisionState>,
    /// Each output's latest measured step, at most [`MAX_OUTPUTS`] (empty: none in this
    /// window; they come when measured and once a second).
    pub attributes: Vec<OutputAttributes>,
}

#[derive(Serialize)]
struct PointWire<'a> {
    k: u64,
    at_offset_ns: i64,
    y: &'a [f64],
    r: &'a [f64],
    u: &'a [f64],
    tau_sc_ns: Option<i64>,
    tau_ca_ns: Option<i64>,
}

/// Body layout: postcard of this struct.
#[derive(Serialize)]
struct Wire<'a> {
    epoch_offset_ns: i64,
    law: &'a str,
    points: Vec<PointWire<'a>>,
    samples_lost: u64,
    plans_lost: u64,
    health: NodeHealth,
    dropped: u64,
    parameters: Option<Vec<(&'a str, f64)>>,
    supervision: Option<&'a SupervisionState>,
    attributes: &'a [OutputAttributes],
}

impl Telemetry {
    pub(crate) fn emit_body(
        &self,
        header_time: RefTime,
        out: &mut [u8],
        overhead: usize,
    ) -> Result<usize, EncodeError> {
        check_len("law", self.law.len(), MAX_LAW_LEN)?;
        if self.points.is_empty() {
            return Err(EncodeError::InvalidField { field: "points" });
        }
        check_len("points", self.points.len(), MAX_POINTS)?;
        for p in &self.points {
            check_len("y", p.y.len(), MAX_OUTPUTS)?;
            check_len("r", p.r.len(), MAX_OUTPUTS)?;
            check_len("u", p.u.len(), MAX_INPUTS_PER_STEP)?;
            check_finite("y", &p.y)?;
            check_finite("r", &p.r)?;
            check_finite("u", &p.u)?;
        }
        if let Some(parameters) = &self.parameters {
            check_len("parameters", parameters.len(), MAX_LAW_PARAMETERS)?;
            for p in parameters {
                check_len("parameter.name", p.name.len(), MAX_PARAMETER_NAME_LEN)?;
                check_finite("parameter.value", &[p.value])?;
            }
        }
        if let Some(s) = &self.supervision {
            check_len("supervision.mode", s.mode.len(), MAX_OUTPUTS)?;
            check_len("supervision.model", s.model.len(), MAX_OUTPUTS)?;
            check_len("supervision.gains", s.gains.len(), MAX_OUTPUTS)?;
            check_finite("supervision.model", &s.model)?;
            check_finite("supervision.gains", s.gains.as_flattened())?;
        }
        check_len("attributes", self.attributes.len(), MAX_OUTPUTS)?;
        for a in &self.attributes {
            check_finite("attributes", &a.values())?;
            check_finite("attributes.peak_time_s", a.peak_time_s.as_slice())?;
        }
        let wire = Wire {
            epoch_offset_ns: offset_from(self.epoch, header_time),
            law: &self.law,
            points: self
                .points
                .iter()
                .map(|p| PointWire {
                    k: p.k,
                    at_offset_ns: offset_from(p.at, header_time),
                    y: &p.y,
                    r: &p.r,
                    u: &p.u,
                    tau_sc_ns: p.tau_sc.map(TimeDelta::as_nanos),
                    tau_ca_ns: p.tau_ca.map(TimeDelta::as_nanos),
                })
                .collect(),
            samples_lost: self.samples_lost,
            plans_lost: self.plans_lost,
            health: self.health,
            dropped: self.dropped,
            parameters: self
                .parameters
                .as_ref()
                .map(|ps| ps.iter().map(|p| (p.name.as_str(), p.value)).collect()),
            supervision: self.supervision.as_ref(),
            attributes: &self.attributes,
        };
        emit_body(MessageKind::Telemetry, &wire, out, overhead)
    }

    pub(crate) fn parse_body(
        r: &mut BodyReader<'_>,
        header_time: RefTime,
    ) -> Result<Telemetry, DecodeError> {
        let epoch_offset: i64 = r.take("epoch_offset_ns")?;
        let law = r.str("law", MAX_LAW_LEN)?;
        let n = r.len("points", MAX_POINTS)?;
        if n == 0 {
            return Err(DecodeError::InvalidField { field: "points" });
        }
        let mut points = Vec::with_capacity(n);
        for _ in 0..n {
            let k = r.take("point.k")?;
            let at_offset: i64 = r.take("point.at_offset_ns")?;
            let y = r.finite_f64s("y", MAX_OUTPUTS)?;
            let rr = r.finite_f64s("r", MAX_OUTPUTS)?;
            let u = r.finite_f64s("u", MAX_INPUTS_PER_STEP)?;
            let tau_sc_ns: Option<i64> = r.take("tau_sc_ns")?;
            let tau_ca_ns: Option<i64> = r.take("tau_ca_ns")?;
            points.push(TelemetryPoint {
                k,
                at: from_offset(at_offset, header_time),
                y,
                r: rr,
                u,
                tau_sc: tau_sc_ns.map(TimeDelta::from_nanos),
                tau_ca: tau_ca_ns.map(TimeDelta::from_nanos),
            });
        }
        let samples_lost = r.take("samples_lost")?;
        let plans_lost = r.take("plans_lost")?;
        let health = NodeHealth {
            lateness_p99_ns: r.take("lateness_p99_ns")?,
            deadline_misses: r.take("deadline_misses")?,
            sync_bound_ns: r.take("sync_bound_ns")?,
        };
        let dropped = r.take("dropped")?;
        let parameters = match r.take::<u8>("parameters")? {
            0 => None,
            1 => {
                let n = r.len("parameters", MAX_LAW_PARAMETERS)?;
                let mut parameters = Vec::with_capacity(n);
                for _ in 0..n {
                    let name = r.str("parameter.name", MAX_PARAMETER_NAME_LEN)?;
                    let value = finite(r.take("parameter.value")?, "parameter.value")?;
                    parameters.push(LawParameter { name, value });
                }
                Some(parameters)
            }
            _ => {
                return Err(DecodeError::InvalidField {
                    field: "parameters",
                });
            }
        };
        let supervision = match r.take::<u8>("supervision")? {
            0 => None,
            1 => {
                let n = r.len("supervision.mode", MAX_OUTPUTS)?;
                let mut mode = Vec::with_capacity(n);
                for _ in 0..n {
                    mode.push(r.take("supervision.mode")?);
                }
                let model = r.finite_f64s("supervision.model", MAX_OUTPUTS)?;
                let n = r.len("supervision.gains", MAX_OUTPUTS)?;
                let mut gains = Vec::with_capacity(n);
                for index in 0..n {
                    let mut g = [0.0f64; 3];
                    for (j, value) in g.iter_mut().enumerate() {
                        *value = r.take("supervision.gains")?;
                        if !value.is_finite() {
                            return Err(DecodeError::NonFinite {
                                field: "supervision.gains",
                                index: 3 * index + j,
                            });
                        }
                    }
                    gains.push(g);
                }
                Some(SupervisionState {
                    mode,
                    model,
                    gains,
                    refused: r.take("supervision.refused")?,
                    fallbacks: r.take("supervision.fallbacks")?,
                    latched: r.take("supervision.latched")?,
                })
            }
            _ => {
                return Err(DecodeError::InvalidField {
                    field: "supervision",
                });
            }
        };
        let n = r.len("attributes", MAX_OUTPUTS)?;
        let mut attributes = Vec::with_capacity(n);
        for _ in 0..n {
            let output = r.take("attributes.output")?;
            let step_k = r.take("attributes.step_k")?;
            // The five values (and the peak time) are one field to a reader: "attributes".
            let mut v = [0.0; 5];
            for (index, value) in v.iter_mut().enumerate() {
                *value = finite_at(r.take("attributes")?, "attributes", index)?;
            }
            let peak_time_s = match r.take::<u8>("attributes.peak_time_s")? {
                0 => None,
                1 => Some(finite_at(r.take("attributes")?, "attributes", 5)?),
                _ => {
                    return Err(DecodeError::InvalidField {
                        field: "attributes.peak_time_s",
                    });
                }
            };
            let a = OutputAttributes {
                output,
                step_k,
                target: v[0],
                rise_time_s: v[1],
                settling_time_s: v[2],
                overshoot: v[3],
                offset: v[4],
                peak_time_s,
            };
            attributes.push(a);
        }
        Ok(Telemetry {
            epoch: from_offset(epoch_offset, header_time),
            law,
            points,
            samples_lost,
            plans_lost,
            health,
            dropped,
            parameters,
            supervision,
            attributes,
        })
    }
}

/// `value` when it is finite.
fn finite(value: f64, field: &'static str) -> Result<f64, DecodeError> {
    finite_at(value, field, 0)
}

/// `value`, the `index`th of `field`, when it is finite.
fn finite_at(value: f64, field: &'static str, index: usize) -> Result<f64, DecodeError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(DecodeError::NonFinite { field, index })
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use super::*;
    use crate::messages::Message;

    #[derive(Deserialize, Debug)]
    #[allow(dead_code)]
    struct OwnedPoint {
        k: u64,
        at_offset_ns: i64,
        y: Vec<f64>,
        r: Vec<f64>,
        u: Vec<f64>,
        tau_sc_ns: Option<i64>,
        tau_ca_ns: Option<i64>,
    }

    type OwnedSupervision = (Vec<u8>, Vec<f64>, Vec<[f64; 3]>, u64, u64, bool);
    type OwnedAttributes = (u8, u64, f64, f64, f64, f64, f64, Option<f64>);

    #[derive(Deserialize, Debug)]
    struct OwnedWire {
        epoch_offset_ns: i64,
        law: String,
        points: Vec<OwnedPoint>,
        samples_lost: u64,
        plans_lost: u64,
        health: (u64, u64, Option<u64>),
        dropped: u64,
        parameters: Option<Vec<(String, f64)>>,
        supervision: Option<OwnedSupervision>,
        attributes: Vec<OwnedAttributes>,
    }

    pub(crate) fn sample() -> Telemetry {
        let point = |k: u64, y: f64| TelemetryPoint {
            k,
            at: RefTime::from_nanos(10_000_000_000 - 10_000_000 * (1001 - k as i64)),
            y: vec![y, -1.0],
            r: vec![10.0, -10.0],
            u: vec![0.25, 0.5],
            tau_sc: Some(TimeDelta::from_micros(20_500)),
            tau_ca: None,
        };
        Telemetry {
            epoch: RefTime::from_nanos(0),
            law: "gpc-ncs".into(),
            points: vec![point(1000, 9.5), point(1001, 10.5)],
            samples_lost: 3,
            plans_lost: 4,
            health: NodeHealth {
                lateness_p99_ns: 48_000,
                deadline_misses: 1,
                sync_bound_ns: Some(7_000),
            },
            dropped: 0,
            parameters: None,
            supervision: None,
            attributes: Vec::new(),
        }
    }

    /// A servo's window: parameters, supervision and one output's attributes.
    pub(crate) fn servo_sample() -> Telemetry {
        Telemetry {
            law: "servo".into(),
            parameters: Some(vec![
                LawParameter {
                    name: "kp".into(),
                    value: 2.5,
                },
                LawParameter {
                    name: "ki".into(),
                    value: 0.75,
                },
            ]),
            supervision: Some(SupervisionState {
                mode: vec![2, 0],
                model: vec![9.75, -1.0],
                gains: vec![[2.5, 0.75, 0.0], [1.0, 0.0, 0.125]],
                refused: 3,
                fallbacks: 1,
                latched: true,
            }),
            attributes: vec![OutputAttributes {
                output: 1,
                step_k: 400,
                target: -10.0,
                rise_time_s: 0.35,
                settling_time_s: 1.25,
                overshoot: 0.0625,
                offset: -0.001,
                peak_time_s: Some(0.5),
            }],
            ..sample()
        }
    }

    fn parse(body: &[u8]) -> Result<Message, DecodeError> {
        Message::parse_body(
            MessageKind::Telemetry,
            body,
            RefTime::from_nanos(10_000_000_000),
        )
    }

    #[test]
    fn round_trip_and_plain_postcard_agree() {
        let mut buf = [0u8; 512];
        let h = RefTime::from_nanos(10_000_000_000);
        let n = sample().emit_body(h, &mut buf, 41).unwrap();
        let plain: OwnedWire = postcard::from_bytes(&buf[..n]).unwrap();
        assert_eq!(plain.law, "gpc-ncs");
        assert_eq!(plain.epoch_offset_ns, -10_000_000_000);
        assert_eq!(plain.points.len(), 2);
        assert_eq!(plain.points[1].at_offset_ns, 0);
        assert_eq!(plain.points[0].tau_sc_ns, Some(20_500_000));
        assert_eq!((plain.samples_lost, plain.plans_lost), (3, 4));
        assert_eq!(plain.health, (48_000, 1, Some(7_000)));
        assert_eq!(plain.dropped, 0);
        assert_eq!(plain.parameters, None);
        assert_eq!(plain.supervision, None);
        assert!(plain.attributes.is_empty());
        assert_eq!(parse(&buf[..n]), Ok(Message::Telemetry(sample())));
    }

    #[test]
    fn the_laws_state_and_attributes_round_trip() {
        let mut buf = [0u8; 512];
        let h = RefTime::from_nanos(10_000_000_000);
        let n = servo_sample().emit_body(h, &mut buf, 41).unwrap();
        let plain: OwnedWire = postcard::from_bytes(&buf[..n]).unwrap();
        assert_eq!(
            plain.parameters,
            Some(vec![("kp".into(), 2.5), ("ki".into(), 0.75)])
        );
        let (mode, model, gains, refused, fallbacks, latched) = plain.supervision.unwrap();
        assert_eq!((mode, model), (vec![2, 0], vec![9.75, -1.0]));
        assert_eq!(gains[1], [1.0, 0.0, 0.125]);
        assert_eq!((refused, fallbacks, latched), (3, 1, true));
        assert_eq!(
            plain.attributes,
            [(1, 400, -10.0, 0.35, 1.25, 0.0625, -0.001, Some(0.5))]
        );
        assert_eq!(parse(&buf[..n]), Ok(Message::Telemetry(servo_sample())));
        // An empty parameter list is not the same as none in the window.
        let mut t = servo_sample();
        t.parameters = Some(Vec::new());
        t.attributes[0].peak_time_s = None;
        let n = t.emit_body(h, &mut buf, 41).unwrap();
        assert_eq!(parse(&buf[..n]), Ok(Message::Telemetry(t)));
    }

    #[test]
    fn the_largest_state_fits_or_sheds_what_repeats() {
        let full_point = |k: u64| TelemetryPoint {
            k,
            at: RefTime::from_nanos(i64::MIN),
            y: vec![f64::MAX; MAX_OUTPUTS],
            r: vec![f64::MAX; MAX_OUTPUTS],
            u: vec![f64::MAX; MAX_INPUTS_PER_STEP],
            tau_sc: Some(TimeDelta::from_nanos(i64::MAX)),
            tau_ca: Some(TimeDelta::from_nanos(i64::MAX)),
        };
        // MAX_LAW_PARAMETERS names of the longest length beside one point of every output.
        let mut t = servo_sample();
        t.points = vec![full_point(u64::MAX)];
        t.supervision = None;
        t.attributes.clear();
        t.parameters = Some(
            (0..MAX_LAW_PARAMETERS)
                .map(|i| LawParameter {
                    name: format!("{i:0>32}"),
                    value: f64::MAX,
                })
                .collect(),
        );
        let h = RefTime::from_nanos(i64::MAX);
        let mut buf = [0u8; 4096];
        let n = t.emit_body(h, &mut buf, 41).unwrap();
        assert!(n + 41 <= crate::wire::MAX_PACKET_LEN, "parameters: {n}");
        // Everything at its largest does not fit: the codec keeps the last point and the
        // supervision, and sheds the earlier points, the attributes and the parameters.
        t.points = (0..MAX_POINTS as u64).map(full_point).collect();
        t.supervision = Some(SupervisionState {
            mode: vec![2; MAX_OUTPUTS],
            model: vec![f64::MAX; MAX_OUTPUTS],
            gains: vec![[f64::MAX; 3]; MAX_OUTPUTS],
            refused: u64::MAX,
            fallbacks: u64::MAX,
            latched: true,
        });
        t.attributes = vec![servo_sample().attributes[0]; MAX_OUTPUTS];
        let mut codec = crate::Codec::new(
            crate::CodecConfig::new(3, 9)
                .with_key(crate::Key::from_bytes([1; 32]))
                .sending(MessageKind::Telemetry, crate::node_id::SUPERVISOR),
        );
        let mut message = Message::Telemetry(t);
        let len = codec
            .encode_window(&mut message, h, &mut [0u8; crate::BUFFER_LEN])
            .unwrap();
        assert!(len <= crate::wire::MAX_PACKET_LEN);
        let Message::Telemetry(sent) = message else {
            panic!()
        };
        assert_eq!(sent.points.len(), 1);
        assert_eq!(sent.points[0].k, MAX_POINTS as u64 - 1);
        assert!(sent.supervision.is_some());
        assert!(sent.attributes.is_empty() && sent.parameters.is_none());
        // Over the bounds, and non-finite values, are refused.
        let mut long = servo_sample();
        long.parameters = Some(vec![
            LawParameter {
                name: "k".into(),
                value: 1.0
            };
            MAX_LAW_PARAMETERS + 1
        ]);
        assert!(matches!(
            long.emit_body(h, &mut buf, 41),
            Err(EncodeError::TooLong {
                field: "parameters",
                ..
            })
        ));
        let mut nan = servo_sample();
        nan.attributes[0].overshoot = f64::NAN;
        assert!(matches!(
            nan.emit_body(h, &mut buf, 41),
            Err(EncodeError::NonFinite { .. })
        ));
        let mut nan = servo_sample();
        if let Some(s) = &mut nan.supervision {
            s.gains[0][2] = f64::INFINITY;
        }
        assert!(matches!(
            nan.emit_body(h, &mut buf, 41),
            Err(EncodeError::NonFinite { .. })
        ));
    }

    #[test]
    fn refuses_empty_or_too_many_points_long_names_and_non_finite_values() {
        let mut buf = [0u8; 1500];
        let h = RefTime::from_nanos(0);
        let mut t = sample();
        t.points.clear();
        assert_eq!(
            t.emit_body(h, &mut buf, 41),
            Err(EncodeError::InvalidField { field: "points" })
        );
        let mut t = sample();
        t.points = vec![t.points[0].clone(); MAX_POINTS + 1];
        assert!(matches!(
            t.emit_body(h, &mut buf, 41),
            Err(EncodeError::TooLong {
                field: "points",
                ..
            })
        ));
        let mut t = sample();
        t.law = "x".repeat(MAX_LAW_LEN + 1);
        assert!(matches!(
            t.emit_body(h, &mut buf, 41),
            Err(EncodeError::TooLong { field: "law", .. })
        ));
        let mut t = sample();
        t.points[1].u[0] = f64::NAN;
        assert_eq!(
            t.emit_body(h, &mut buf, 41),
            Err(EncodeError::NonFinite {
                field: "u",
                index: 0
            })
        );
        // A body with zero points is refused by the decoder too.
        let n = sample().emit_body(h, &mut buf, 41).unwrap();
        let law_end = 5 + 1 + "gpc-ncs".len();
        let mut body = buf[..law_end].to_vec();
        body.push(0);
        // samples_lost .. dropped, then no parameters, no supervision, no attributes.
        body.extend_from_slice(&buf[n - 10..n]);
        assert!(parse(&body).is_err());
    }
}
