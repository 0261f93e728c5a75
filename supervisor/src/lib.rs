//! The knowledge-based supervisory controller of thesis Ch. 7 as sans-IO cores.
#![forbid(unsafe_code)]

pub mod attributes;
pub mod evaluator;
pub mod fuzzy;
pub mod mrafc;
pub mod mrfc;
pub mod reference_model;
pub mod servo;
