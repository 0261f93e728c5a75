//! Constrained state-space MPC with buffered predicted inputs (thesis
//! Ch. 4): the strategy `mpc`.
//!
//! Why a separate family from [`crate::gpc`]: Ch. 4 predicts the full measured state with a
//! 4-state model, weights a terminal state (`P0` as a fraction of the open-loop cost `U∞`),
//! and, above all, respects input and state bounds, which needs a QP every tick instead of a
//! cached linear gain. The controller still sends its whole plan every tick so the actuator
//! can bridge network delay and loss from its buffer.
//!
//! | module | thesis | what |
//! |---|---|---|
//! | [`model`] | (2.17), (4.5), (4.41) | `A, B` (the X-axis model), the Lyapunov equation for `U∞`, a Riccati step |
//! | [`condensed`] | §4.2.1, (4.9)–(4.21) | the dense QP in the plan: `J_r`, `F_r`, bound rows, soft state bounds |
//! | [`qp`] | — | the allocation-free primal active-set solver with a deadline |
//! | [`observer`] | §4.1, (4.2) | the extended state observer for missing state packets |
//! | [`output_feedback`] | (3.2)–(3.7), Ch. 4 | `feedback = "output"`: the CARIMA model's incremental realisation, its state from the estimated output history, the QP with a tracking term |
//! | [`controller`] | §4.1, §4.3.2 | the `mpc` tick: observe, warm-start, solve, return the plan |
//! | [`explicit`] | App. B | the multi-parametric QP, its binary search tree and the online lookup (`ncs analyze explicit`) |
//!
//! Units: the model, weights and bounds are normalised (thesis §2.4.2); the controller
//! converts sensor packets and plans with its `state-scale` and `input-scale`.
//!
//! The offline analyses of this family (the stability test of Thm 4.3 and the tolerable
//! estimation error of Ch. 5) are in the `ncs-design` crate.

pub mod condensed;
pub mod controller;
pub mod explicit;
pub mod model;
pub mod observer;
pub mod output_feedback;
pub mod qp;

#[cfg(test)]
mod tests;

pub use controller::{Mpc, MpcConfig, MpcConfigError, MpcCounters, MpcFeedback, MpcTickInfo};
pub use output_feedback::OutputMpc;
