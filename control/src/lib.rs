//! Models, estimators and control laws for networked control: ARX/CARIMA, GPC, RLS, trajectories.
#![forbid(unsafe_code)]
// The numeric kernels index several arrays with one loop variable, as the equations do
// (`out[r] += B[(r, c)] * du[c]`); iterator chains would hide the correspondence.
#![allow(clippy::needless_range_loop)]

pub mod carima;
pub mod deadband;
pub mod estimator;
pub mod gpc;
pub mod gpc_local;
pub mod gpc_ncs;
pub mod horizon;
mod linalg;
pub mod pid;
pub mod plan;
pub mod reference;
pub mod ring;
pub mod rls;
