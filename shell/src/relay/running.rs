//! The running relay: its forwarding threads and, when configured, its control server.
//!
//! This module owns both so that neither knows the other: the control server drives the
//! forwarder through a [`RelayHandle`], and the forwarder never reaches up to the server.

use std::net::SocketAddr;

use super::config::{DaemonError, RelayConfig};
use super::control::ControlServer;
use super::forwarder::{Forwarder, RelayHandle};
use super::snapshot::RelaySnapshot;

/// A running relay. Dropping it without [`Relay::shutdown`] stops the threads too.
#[derive(Debug)]
pub struct Relay {
    forwarder: Forwarder,
    control: Option<ControlServer>,
}

impl Relay {
    /// Checks the configuration, binds every socket (the control socket too, if configured)
    /// and starts the threads. Returns once the relay is forwarding.
    pub fn start(config: RelayConfig) -> Result<Relay, DaemonError> {
        let forwarder = Forwarder::start(&config)?;
        let control = match config.control {
            Some(addr) => Some(ControlServer::start(
                addr,
                config.control_access.clone(),
                config.log_interval,
                forwarder.handle(),
            )?),
            None => None,
        };
        Ok(Relay { forwarder, control })
    }

    /// The bound `(listen, forward-side)` addresses of each flow, in configuration order.
    pub fn flow_addresses(&self) -> Vec<(String, SocketAddr)> {
        self.forwarder.flow_addresses()
    }

    /// The bound juggling socket.
    pub fn juggle_addr(&self) -> Option<SocketAddr> {
        self.forwarder.juggle_addr()
    }

    /// The bound control endpoint.
    pub fn control_addr(&self) -> Option<SocketAddr> {
        self.control.as_ref().map(ControlServer::addr)
    }

    /// A handle for reading stats and reconfiguring from other threads.
    pub fn handle(&self) -> RelayHandle {
        self.forwarder.handle()
    }

    /// Every counter, the control socket's refusals included.
    pub fn snapshot(&self) -> RelaySnapshot {
        let mut snapshot = self.forwarder.handle().snapshot();
        snapshot.control = self.control.as_ref().map(ControlServer::snapshot);
        snapshot
    }

    /// Stops every thread (packets still held are dropped) and returns the final counters.
    pub fn shutdown(mut self) -> RelaySnapshot {
        if let Some(control) = &mut self.control {
            control.stop();
        }
        self.forwarder.stop();
        self.snapshot()
    }
}
