//! The naive remote GPC (`gpc-local`): the thesis's baseline (thesis §3.3.1,
//! Fig. 3.4; the thesis describes it in one sentence, the details are this project's).
//!
//! The same GPC as [`crate::gpc_ncs::GpcNcs`], used as if the network were not there: the newest
//! received measurement is taken as `y(k)` (the output history is the sequence of newest values
//! seen at each tick), there is no estimator and no buffering, the horizon is fixed at
//! `Hu = α + β`, only `u(k)` is sent and the input history is the computed one. Over a network
//! it goes unstable once the mean delay passes about half a sample, which is what the
//! thesis's strategy is measured against.

use crate::carima::Carima;
use crate::gpc::{Gpc, Weights, plan_from_moves};
use crate::gpc_ncs::{ControllerConfigError, GpcNcsConfig, SampleError};
use crate::horizon::HorizonRule;
use crate::law::{
    ControlLaw, HandOver, HistoryEntry, LawCounters, LawTickInfo, NoPlan, ParameterError,
    ParameterInfo, checked, indexed,
};
use crate::reference::{Reference, ReferenceError};
use crate::ring::{IndexedRing, SlotState};
use ncs_protocol::PlanView;
use ncs_protocol::time::TimeDelta;

pub use crate::counters::GpcLocalCounters;

/// The naive remote GPC core.
#[derive(Debug)]
pub struct GpcLocal {
    p: usize,
    m: usize,
    gpc: Gpc,
    rule: HorizonRule,
    weights: Weights,
    u_limit: Vec<f64>,
    out_scale: Vec<f64>,
    in_scale: Vec<f64>,
    references: Vec<Reference>,
    newest_index: i64,
    newest: Vec<f64>,
    last_tick: Option<i64>,
    y: IndexedRing,
    u: IndexedRing,
    reference_buf: Vec<f64>,
    plan_buf: Vec<f64>,
    out_buf: Vec<f64>,
    counters: GpcLocalCounters,
}

impl GpcLocal {
    /// Built from the same settings as `gpc-ncs` (estimator, history mode, RLS, schedule and
    /// dead-band settings do not apply).
    /// `period` is the loop's `h`, which turns the reference's times into steps.
    pub fn new(config: &GpcNcsConfig, period: TimeDelta) -> Result<Self, ControllerConfigError> {
        let model = config.model.build()?;
        let references = config.reference.build(model.outputs(), period)?;
        Self::with_model(config, model, references)
    }

    /// As [`GpcLocal::new`] with the model and references given directly.
    pub fn with_model(
        config: &GpcNcsConfig,
        model: Carima,
        references: Vec<Reference>,
    ) -> Result<Self, ControllerConfigError> {
        let (p, m) = (model.outputs(), model.inputs());
        if references.len() != p {
            return Err(ReferenceError::Count {
                got: references.len(),
                want: p,
            }
            .into());
        }
        let g = &config.gpc;
        let ch = |v: &[f64], n, name| {
            crate::gpc::per_channel(v, n).ok_or(ControllerConfigError::Channels {
                name,
                got: v.len(),
                want: n,
            })
        };
        let weights = Weights {
            q: ch(&g.q, p, "gpc.q")?,
            r: ch(&g.r, m, "gpc.r")?,
        };
        let u_limit = ch(&g.u_limit, m, "gpc.u-limit")?;
        let out_scale = ch(&config.scaling.output, p, "scaling.output")?;
        let in_scale = ch(&config.scaling.input, m, "scaling.input")?;
        if out_scale
            .iter()
            .chain(&in_scale)
            .any(|v| !(v.is_finite() && *v != 0.0))
        {
            return Err(ControllerConfigError::Range(
                "scaling factors must be finite and non-zero",
            ));
        }
        if g.h1 == 0 || g.alpha + g.beta == 0 || g.alpha + g.beta + 1 < g.h1 {
            return Err(ControllerConfigError::Value {
                key: "gpc.h1",
                value: g.h1.to_string(),
                expected: format!(
                    "1 to alpha + beta + 1 = {}, with alpha + beta >= 1 (gpc.alpha = {}, gpc.beta = {})",
                    g.alpha + g.beta + 1,
                    g.alpha,
                    g.beta
                ),
            });
        }
        let rule = HorizonRule {
            alpha: g.alpha,
            beta: g.beta,
            h1: g.h1,
            hu_max: g.alpha + g.beta,
        };
        let h = rule.horizons(0);
        let model = model.with_dead_time(g.h1);
        let depth = model.na().max(model.nb()) + 4;
        let mut gpc = Gpc::new(model, h.h2, 1);
        gpc.gain(h, &weights)?;
        Ok(Self {
            p,
            m,
            gpc,
            rule,
            weights,
            u_limit,
            out_scale,
            in_scale,
            references,
            newest_index: -1,
            newest: vec![0.0; p],
            last_tick: None,
            y: IndexedRing::new(p, depth),
            u: IndexedRing::new(m, depth),
            reference_buf: vec![0.0; h.rows() * p],
            plan_buf: vec![0.0; (h.hu + 1) * m],
            out_buf: vec![0.0; m],
            counters: GpcLocalCounters::default(),
        })
    }

    /// Counters.
    pub fn counters(&self) -> GpcLocalCounters {
        self.counters
    }

    /// A sensor sample in physical units; only the newest (by index) is kept.
    pub fn handle_sample(&mut self, k_sample: u64, outputs: &[f64]) -> Result<(), SampleError> {
        let result = if outputs.len() != self.p {
            Err(SampleError::Width {
                got: outputs.len(),
                want: self.p,
            })
        } else if outputs.iter().any(|v| !v.is_finite()) {
            Err(SampleError::NonFinite)
        } else {
            match i64::try_from(k_sample) {
                Err(_) => Err(SampleError::Future(k_sample)),
                Ok(k) if self.last_tick.is_some_and(|last| k > last + 1) => {
                    Err(SampleError::Future(k_sample))
                }
                Ok(k) if k <= self.newest_index => Err(SampleError::Stale(k_sample)),
                Ok(k) => {
                    self.newest_index = k;
                    for (i, v) in outputs.iter().enumerate() {
                        self.newest[i] = v / self.out_scale[i];
                    }
                    Ok(())
                }
            }
        };
        match result {
            Ok(()) => self.counters.samples += 1,
            Err(_) => self.counters.samples_dropped += 1,
        }
        result
    }

    /// Computes `u(k)` from the newest measurement; a one-step plan in physical units.
    pub fn tick(&mut self, k: u64) -> Option<PlanView<'_>> {
        self.run_tick(k).ok()
    }

    /// [`GpcLocal::tick`] with the reason when there is no plan.
    fn run_tick(&mut self, k: u64) -> Result<PlanView<'_>, NoPlan> {
        let k_i = i64::try_from(k).map_err(|_| NoPlan::NotMonotonic)?;
        if self.last_tick.is_some_and(|last| k_i <= last) {
            return Err(NoPlan::NotMonotonic);
        }
        self.counters.ticks += 1;
        // Skipped ticks: hold the last output and input.
        if let Some(last) = self.last_tick {
            for t in (last + 1).max(k_i - self.y.capacity() as i64)..k_i {
                let (yp, up) = (self.y.get(t - 1).to_vec(), self.u.get(t - 1).to_vec());
                self.y.set(t, &yp, SlotState::Measured);
                self.u.set(t, &up, SlotState::Measured);
            }
        }
        self.last_tick = Some(k_i);
        self.y.set(k_i, &self.newest, SlotState::Measured);
        let h = self.rule.horizons(0);
        let p = self.p;
        for (row, j) in (h.h1..=h.h2).enumerate() {
            for i in 0..p {
                self.reference_buf[row * p + i] =
                    self.references[i].value(k_i + j as i64) / self.out_scale[i];
            }
        }
        let ok = self.gpc.free_response(&self.y, &self.u, k_i, h.h2).is_ok();
        let du = if ok {
            self.gpc.solve(h, &self.weights, &self.reference_buf).ok()
        } else {
            None
        };
        let finite = du.is_some_and(|d| d.iter().all(|v| v.is_finite()));
        if let (true, Some(du)) = (finite, du) {
            plan_from_moves(self.u.get(k_i - 1), du, &self.u_limit, &mut self.plan_buf);
        }
        if !finite {
            self.counters.failed += 1;
            let hold = self.u.get(k_i - 1).to_vec();
            self.u.set(k_i, &hold, SlotState::Measured);
            return Err(NoPlan::NonFinite);
        }
        let first = &self.plan_buf[..self.m];
        self.u.set(k_i, first, SlotState::Measured);
        for i in 0..self.m {
            self.out_buf[i] = self.plan_buf[i] * self.in_scale[i];
        }
        self.counters.plans += 1;
        Ok(PlanView {
            computed_at: k,
            first_step: k,
            inputs_per_step: self.m,
            inputs: &self.out_buf,
        })
    }

    fn law_parameters(&self) -> Vec<ParameterInfo> {
        let (p, m) = (self.p, self.m);
        let q = self
            .weights
            .q
            .iter()
            .enumerate()
            .map(|(i, v)| ParameterInfo {
                name: indexed("q", i, p),
                description: "output error weight",
                value: *v,
                min: 0.0,
                max: 1e9,
                integer: false,
            });
        let r = self
            .weights
            .r
            .iter()
            .enumerate()
            .map(|(i, v)| ParameterInfo {
                name: indexed("r", i, m),
                description: "input move weight",
                value: *v,
                min: 0.0,
                max: 1e9,
                integer: false,
            });
        q.chain(r).collect()
    }
}

impl ControlLaw for GpcLocal {
    fn name(&self) -> &'static str {
        "gpc-local"
    }

    /// The set-points replace the configured references from the next tick: the future
    /// reference over the prediction horizon is then the constant set-point of each output
    /// (no preview of a later change).
    fn handle_set_reference(&mut self, values: &[f64]) -> Result<(), String> {
        self.references = crate::reference::set_points(values, self.p)?;
        Ok(())
    }

    fn outputs(&self) -> usize {
        self.p
    }

    fn inputs(&self) -> usize {
        self.m
    }

    fn max_plan_steps(&self) -> usize {
        1
    }

    fn handle_sample(&mut self, k: u64, outputs: &[f64]) -> Result<(), SampleError> {
        self.handle_sample(k, outputs)
    }

    /// The naive GPC keeps its computed inputs as history: a report is checked for width only.
    fn handle_actuator_report(
        &mut self,
        _step: u64,
        applied: &[f64],
        _tau_ca: Option<TimeDelta>,
    ) -> Result<(), SampleError> {
        if applied.len() != self.m {
            return Err(SampleError::Width {
                got: applied.len(),
                want: self.m,
            });
        }
        Ok(())
    }

    fn tick_with_deadline(
        &mut self,
        k: u64,
        _deadline: &mut dyn FnMut() -> bool,
    ) -> Result<PlanView<'_>, NoPlan> {
        self.run_tick(k)
    }

    fn counters(&self) -> LawCounters {
        LawCounters::GpcLocal(self.counters)
    }

    fn tick_info(&self) -> LawTickInfo {
        let h = self.rule.horizons(0);
        LawTickInfo {
            hu: Some(h.hu),
            h2: Some(h.h2),
            weight: self.weights.q.first().copied(),
        }
    }

    fn parameters(&self) -> Vec<ParameterInfo> {
        self.law_parameters()
    }

    fn set_parameter(&mut self, name: &str, value: f64) -> Result<(), ParameterError> {
        let list = self.law_parameters();
        let info = checked("gpc-local", &list, name, value)?;
        let index = list.iter().position(|p| p.name == info.name).unwrap_or(0);
        let mut weights = self.weights.clone();
        if index < self.p {
            weights.q[index] = value;
        } else {
            weights.r[index - self.p] = value;
        }
        self.gpc
            .gain(self.rule.horizons(0), &weights)
            .map_err(|e| ParameterError::Rejected {
                name: name.to_owned(),
                value,
                reason: e.to_string(),
            })?;
        self.weights = weights;
        Ok(())
    }

    /// Its histories: the newest output seen at each tick and the inputs it computed.
    fn hand_over(&self) -> HandOver {
        let Some(last) = self.last_tick else {
            return HandOver::default();
        };
        let from = (last - self.y.capacity() as i64 + 1).max(0);
        let entries = |ring: &IndexedRing, scale: &[f64]| {
            (from..=last)
                .filter(|t| ring.state(*t) != SlotState::Empty)
                .map(|t| HistoryEntry {
                    step: t as u64,
                    values: ring.get(t).iter().zip(scale).map(|(v, s)| v * s).collect(),
                    measured: false,
                })
                .collect::<Vec<_>>()
        };
        let mut outputs = entries(&self.y, &self.out_scale);
        if let (Ok(step), Some(newest)) = (u64::try_from(self.newest_index), outputs.last_mut()) {
            newest.step = newest.step.min(step);
            newest.measured = true;
        }
        HandOver {
            last_tick: u64::try_from(last).ok(),
            inputs: entries(&self.u, &self.in_scale),
            outputs,
            tau_ca: None,
            last_plan: None,
        }
    }

    /// The GPC's output and input windows are filled from the handed-over history, so the
    /// first move continues from the applied input.
    fn take_over(&mut self, from: &HandOver) {
        let Some(last) = from.last_tick.and_then(|k| i64::try_from(k).ok()) else {
            return;
        };
        let (p, m) = (self.p, self.m);
        let oldest = last - self.y.capacity() as i64 + 1;
        let mut scratch = vec![0.0; p.max(m)];
        for entry in from.inputs.iter().filter(|e| e.values.len() == m) {
            let Ok(t) = i64::try_from(entry.step) else {
                continue;
            };
            if t < oldest || t > last {
                continue;
            }
            for (i, v) in entry.values.iter().enumerate() {
                scratch[i] = v / self.in_scale[i];
            }
            self.u.set(t, &scratch[..m], SlotState::Measured);
        }
        // The output history is the newest value known at each tick.
        let mut newest: Option<&HistoryEntry> = None;
        let mut outputs = from
            .outputs
            .iter()
            .filter(|e| e.values.len() == p)
            .peekable();
        for t in oldest.max(0)..=last {
            while let Some(e) = outputs.next_if(|e| i64::try_from(e.step).is_ok_and(|s| s <= t)) {
                newest = Some(e);
            }
            if let Some(e) = newest {
                for (i, v) in e.values.iter().enumerate() {
                    scratch[i] = v / self.out_scale[i];
                }
                self.y.set(t, &scratch[..p], SlotState::Measured);
            }
        }
        if let Some(e) = from
            .newest_measured_output()
            .filter(|e| e.values.len() == p)
        {
            self.newest_index = i64::try_from(e.step).unwrap_or(self.newest_index);
            for (i, v) in e.values.iter().enumerate() {
                self.newest[i] = v / self.out_scale[i];
            }
        }
        self.last_tick = Some(last);
    }
}
