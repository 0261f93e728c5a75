//! Node ids with a fixed meaning.
//!
//! A run's four nodes take their ids from the experiment file (`[nodes]`, 1 to 4 by default).
//! The processes around them that speak the protocol too have ids of their own, fixed here so
//! that every node can name them as a sender or destination without configuration, and so that
//! the experiment file can refuse them for a node.

/// The clocksync server on the reference node's host: the destination of every clock request
/// and the sender of every clock reply.
pub const CLOCK_SERVER: u16 = 0;
/// The supervisor node (`supervisor-node`, thesis Fig. 7.3): the destination of the servo's
/// state, and the sender of the supervisory decisions the controller takes from it (gain sets
/// and the servo's `mrfc[i]` parameters, nothing else).
pub const SUPERVISION: u16 = 0xFFFD;
/// The run supervisor (`ncs start`, `ncs send`, the web service): the only sender of run
/// control, and of the operator's commands.
pub const SUPERVISOR: u16 = 0xFFFE;
/// A measuring client that is not a node of any run (`clocksync probe`).
pub const PROBE: u16 = 0xFFFF;

/// Whether `id` is one of the fixed ids above, which no node of a run may take.
pub const fn is_reserved(id: u16) -> bool {
    matches!(id, CLOCK_SERVER | SUPERVISION | SUPERVISOR | PROBE)
}
