//! Models, estimators and control laws for networked control: ARX/CARIMA, GPC, RLS, trajectories.
#![forbid(unsafe_code)]

pub mod carima;
pub mod estimator;
pub mod gpc;
pub mod horizon;
mod linalg;
pub mod ring;
pub mod rls;
