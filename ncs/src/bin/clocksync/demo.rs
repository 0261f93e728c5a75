//! `clocksync demo`: server and probe in one process on loopback, against a synthetic clock
//! error, so a newcomer sees the estimator work (and how well) in a few seconds.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use ncs_runtime::clock::now_local;
use ncs_runtime::socket::{UdpConfig, bind_udp};

use clocksync::client::ClientConfig;

use crate::probe::{ProbeOutcome, bind_for, probe};
use crate::serve::serve;
use crate::sim_clock::SimClock;
use crate::wire::{ClientWire, ServerWire};

/// Run the demo; returns the probe's outcome.
pub fn demo(config: ClientConfig, offset_ns: i64, drift_ppm: f64) -> anyhow::Result<ProbeOutcome> {
    let loopback: SocketAddr = "127.0.0.1:0".parse()?;
    let mut server_config = UdpConfig::new(loopback);
    server_config.read_timeout = Some(Duration::from_millis(20));
    let server_endpoint = bind_udp(&server_config).context("binding the demo server")?;
    let server_addr = server_endpoint
        .local_addr()
        .context("reading the server's port")?;
    let client_endpoint = bind_for(server_addr, true)?;
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let server = scope.spawn(|| serve(&server_endpoint, ServerWire::new(None), &stop));
        let sim = SimClock::new(now_local(), offset_ns, drift_ppm);
        let outcome = probe(
            &client_endpoint,
            server_addr,
            config,
            ClientWire::new(None),
            sim,
        );
        stop.store(true, Ordering::Relaxed);
        match server.join() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e.context("demo server failed")),
            Err(_) => anyhow::bail!("demo server thread panicked"),
        }
        outcome
    })
}
