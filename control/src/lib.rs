//! The control mathematics of the networked control system: the thesis's predictive networked
//! controller (multivariable GPC with estimation of missing outputs, a delay-dependent horizon,
//! delay-scheduled weights and online identification) and its baselines, as deterministic,
//! sans-IO code.
//!
//! Nothing here reads a clock, a socket or a global RNG. Time is the sample index `k` (the
//! common language of all nodes) plus integer-nanosecond delays; the node shells
//! translate protocol messages into the calls below and the returned plans back into messages.
//! A plan is the protocol's borrowed [`ncs_protocol::PlanView`], the one plan type the laws, the
//! messages and the actuator share.
//!
//! | module | thesis | what |
//! |---|---|---|
//! | [`carima`] | (3.1), §3.1.2 | CARIMA model, the manipulator model, simulator, step/impulse responses |
//! | [`estimator`] | (3.2)–(3.7), §3.1.2 | minimum-effort estimator of missing outputs |
//! | [`gpc`] | (3.8)–(3.18), §3.1.3–3.1.4 | free response, dynamic matrix, closed-form gains (cached by horizon) |
//! | [`horizon`] | §3.1.4, §3.1.6 | `Hu = α + ⌈τ_ca/h⌉ + β`, EWMA, weight schedule |
//! | [`rls`] | (3.19)–(3.22), §3.1.5 | normalized-gain RLS with forgetting, PRBS excitation |
//! | [`reference`], [`deadband`] | (3.23)–(3.27), §3.2 | quintic/sine/square/step references, dead-band term |
//! | [`law`] | — | the [`law::ControlLaw`] trait every strategy implements: samples and reports in, plans out, run-time parameters, hand-over |
//! | [`history`] | — | the output, input and plan history the laws share |
//! | [`pid`] | — | the PID baseline |
//! | [`gpc_ncs`] | §3.1, program steps of §3.1.6 | the `gpc-ncs` controller tick |
//! | [`delay_compensation`] | — | `gpc-ncs` planning from the step where the plan takes effect (`[controller.gpc.compensation]`) |
//! | [`gpc_local`] | §3.3.1, Fig. 3.4 | the naive remote GPC baseline (`gpc-local`) |
//! | [`mpc`] | Ch. 4 | constrained MPC (`mpc`): online QP and the explicit search tree |
//! | [`hinf`] | the paper | the robust H∞ tracking law (`hinf`), its `[hinf]` table and gains file |
//!
//! The offline tools (H∞ synthesis and analysis, the MPC stability and estimation-error
//! bounds) are in the `ncs-design` crate: nothing here links an SDP solver or a BLAS.
//!
//! Driving the `gpc-ncs` core (see [`gpc_ncs`] for the full contract):
//!
//! ```
//! use ncs_control::gpc_ncs::{GpcNcs, GpcNcsConfig};
//! use ncs_protocol::time::TimeDelta;
//! let mut ctrl = GpcNcs::new(&GpcNcsConfig::default(), TimeDelta::from_millis(10)).unwrap();
//! // Sensor packet for sample 0 (positions in mm), then the tick for k = 0.
//! ctrl.handle_sample(0, &[0.0, 0.0]).unwrap();
//! let plan = ctrl.tick(0).unwrap();
//! assert_eq!((plan.first_step, plan.steps(), plan.inputs_per_step), (0, 5, 2)); // u(0) … u(4), in mA
//! ```
//!
//! The regression vectors (E1, G1–G3, the Diophantine polynomials, RLS, Q1: numbers from an
//! independent implementation of the same equations, not from the thesis) are unit tests next
//! to the code they check; the closed-loop regressions R0–R2 run in `tests/regression.rs` with
//! the discrete timing model defined there.
#![forbid(unsafe_code)]
// The numeric kernels index several arrays with one loop variable, as the equations do
// (`out[r] += B[(r, c)] * du[c]`); iterator chains would hide the correspondence.
#![allow(clippy::needless_range_loop)]

pub mod carima;
pub mod counters;
pub mod deadband;
pub mod delay_compensation;
pub mod estimator;
pub mod gpc;
pub mod gpc_local;
pub mod gpc_ncs;
pub mod hinf;
pub mod history;
pub mod horizon;
pub mod law;
mod linalg;
pub mod mpc;
pub mod one_step;
pub mod pid;
mod plan;
pub mod reference;
pub mod ring;
pub mod rls;
