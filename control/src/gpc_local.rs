//! The naive remote GPC (`gpc-local`): the thesis's baseline (reference §13.5).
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
use crate::plan::Plan;
use crate::reference::{Reference, ReferenceError};
use crate::ring::{IndexedRing, SlotState};

/// Counters of the naive controller.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub struct GpcLocalCounters {
    /// Ticks run.
    pub ticks: u64,
    /// Inputs produced.
    pub plans: u64,
    /// Ticks with non-finite results or solver failures (nothing sent).
    pub failed: u64,
    /// Samples accepted.
    pub samples: u64,
    /// Samples dropped.
    pub samples_dropped: u64,
}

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
    pub fn new(config: &GpcNcsConfig) -> Result<Self, ControllerConfigError> {
        let model = config.model.build()?;
        let references = config.reference.build(model.outputs())?;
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
            return Err(ControllerConfigError::Range(
                "need alpha + beta + 1 >= h1 >= 1",
            ));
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
    pub fn on_sensor(&mut self, k_sample: u64, outputs: &[f64]) -> Result<(), SampleError> {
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
    pub fn tick(&mut self, k: u64) -> Option<Plan<'_>> {
        let k_i = i64::try_from(k).ok()?;
        if self.last_tick.is_some_and(|last| k_i <= last) {
            return None;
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
            return None;
        }
        let first = &self.plan_buf[..self.m];
        self.u.set(k_i, first, SlotState::Measured);
        for i in 0..self.m {
            self.out_buf[i] = self.plan_buf[i] * self.in_scale[i];
        }
        self.counters.plans += 1;
        Some(Plan {
            computed_at: k,
            first_step: k,
            m: self.m,
            inputs: &self.out_buf,
        })
    }
}
