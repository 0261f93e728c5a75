//! The data-acquisition boundary between the nodes and the plant.
#![forbid(unsafe_code)]
