//! The [`Daq`] trait: what a sensor or actuator shell needs from the plant's I/O hardware.
//!
//! Calls block for the duration of one conversion or transfer (microseconds on a board, a
//! loopback round trip for the virtual DAQ) and must be bounded: a shell calls them from its
//! real-time tick thread, so an implementation has a timeout and fails with a typed error
//! rather than waiting for ever.

use ncs_protocol::time::RefTime;

use crate::wire::{Refusal, WireError};

/// What a read returned besides the values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DaqReading {
    /// When the plant says the outputs were sampled (reference time), if the DAQ knows; a
    /// hardware board does not, the virtual DAQ reports the simulator's time.
    pub plant_time: Option<RefTime>,
    /// Requests it took (1 unless a retry was needed).
    pub attempts: u32,
}

/// Why a DAQ operation failed. The shell counts it and goes on (a missed sample, a write
/// repeated at the next tick); none of these is fatal to a running loop.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DaqError {
    /// No valid reply within the timeout, after every retry.
    #[error("no reply to {operation} after {attempts} attempts")]
    Timeout {
        /// `"describe"`, `"read"` or `"write"`.
        operation: &'static str,
        /// Requests sent.
        attempts: u32,
    },
    /// The caller's buffer or input slice does not match the channel count.
    #[error("{direction} channel count mismatch: expected {expected}, got {got}")]
    ChannelCount {
        /// `"output"` or `"input"`.
        direction: &'static str,
        /// What the DAQ has.
        expected: usize,
        /// What was given (or what the device replied).
        got: usize,
    },
    /// An input to write is NaN or infinite; nothing was written.
    #[error("input {index} is not finite; nothing written")]
    NonFiniteInput {
        /// Index of the first bad value.
        index: usize,
    },
    /// The device refused the request.
    #[error("DAQ refused the request: {0}")]
    Refused(Refusal),
    /// A request could not be encoded (a channel count beyond the protocol's limit).
    #[error("could not encode the request")]
    Encode(#[source] WireError),
    /// The transport failed (socket error, server port closed).
    #[error("DAQ transport error")]
    Io(#[source] std::io::Error),
}

/// A data-acquisition device: a fixed number of output channels to read (the plant's
/// measurements) and input channels to write (its actuator commands).
pub trait Daq {
    /// Number of plant outputs [`Daq::read`] fills.
    fn output_count(&self) -> usize;

    /// Number of plant inputs [`Daq::write`] takes.
    fn input_count(&self) -> usize;

    /// Samples every output channel into `out` (exactly [`Daq::output_count`] values). Values
    /// may be NaN where a channel has failed; the caller's signal path deals with that.
    fn read(&mut self, out: &mut [f64]) -> Result<DaqReading, DaqError>;

    /// Writes every input channel (exactly [`Daq::input_count`] finite values). The inputs hold
    /// until the next write.
    fn write(&mut self, inputs: &[f64]) -> Result<(), DaqError>;

    /// The device's own counters (retries, stale or malformed replies, ...) as a JSON
    /// snapshot for the node's stats file; `None` if it keeps none.
    fn diagnostics(&self) -> Option<serde_json::Value> {
        None
    }
}

impl<D: Daq + ?Sized> Daq for Box<D> {
    fn output_count(&self) -> usize {
        (**self).output_count()
    }
    fn input_count(&self) -> usize {
        (**self).input_count()
    }
    fn read(&mut self, out: &mut [f64]) -> Result<DaqReading, DaqError> {
        (**self).read(out)
    }
    fn write(&mut self, inputs: &[f64]) -> Result<(), DaqError> {
        (**self).write(inputs)
    }
    fn diagnostics(&self) -> Option<serde_json::Value> {
        (**self).diagnostics()
    }
}
