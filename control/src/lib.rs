//! Models, estimators and control laws for networked control: ARX/CARIMA, GPC, RLS, trajectories.
#![forbid(unsafe_code)]

pub mod carima;
pub mod deadband;
pub mod estimator;
pub mod gpc;
pub mod horizon;
mod linalg;
pub mod pid;
pub mod reference;
pub mod ring;
pub mod rls;
