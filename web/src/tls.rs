//! HTTPS: the service's routes, page and `/ws` (then `wss://`) over TLS (`ncs-web serve
//! --tls-cert PEM --tls-key PEM`).
//!
//! rustls with the `ring` provider, over TLS 1.2 and 1.3, no client certificates. The
//! certificate file holds the chain, leaf first; the key file one private key (PKCS #8,
//! PKCS #1 or SEC1), both PEM. ALPN offers only `http/1.1`, the protocol `/ws` upgrades from.
//!
//! Why a listener of its own and not TLS inside `axum::serve`'s accept: a handshake takes
//! round trips, and a client that opens a connection and sends nothing would hold up every
//! other client if the accept loop waited for it. Here one task accepts TCP connections and
//! each handshake runs in a task of its own, bounded by [`HANDSHAKE_TIMEOUT`]; the finished
//! streams reach `axum::serve` through a channel. A failed handshake (a plain-HTTP client, a
//! client that does not trust the certificate) ends that connection only; the failures are
//! counted ([`TlsListener::failed_handshakes`]) and logged at debug level.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use rustls::ServerConfig;
use rustls_pki_types::pem::PemObject as _;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio_rustls::TlsAcceptor;
use tokio_rustls::server::TlsStream;

/// How long a client has to finish its handshake.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// Handshaken connections waiting for `axum::serve` to take them.
const READY_QUEUE: usize = 64;

/// A certificate or key that cannot be used; each names its file.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// The file cannot be read.
    #[error("{flag} {}: {source}", path.display())]
    Read {
        /// `--tls-cert` or `--tls-key`.
        flag: &'static str,
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not the PEM expected.
    #[error("{flag} {}: {what}", path.display())]
    Pem {
        /// `--tls-cert` or `--tls-key`.
        flag: &'static str,
        /// The file.
        path: PathBuf,
        /// What was expected and what was found.
        what: String,
    },
    /// rustls refused the pair (a key that does not match the certificate, say).
    #[error("--tls-cert {} with --tls-key {}: {source}", cert.display(), key.display())]
    Pair {
        /// The certificate file.
        cert: PathBuf,
        /// The key file.
        key: PathBuf,
        /// rustls's reason.
        source: rustls::Error,
    },
}

/// The server's TLS settings from a PEM certificate chain and a PEM private key.
pub fn server_config(cert: &Path, key: &Path) -> Result<Arc<ServerConfig>, TlsError> {
    let read = |flag, path: &Path| {
        std::fs::read(path).map_err(|source| TlsError::Read {
            flag,
            path: path.to_path_buf(),
            source,
        })
    };
    let pem = |flag, path: &Path, what: String| TlsError::Pem {
        flag,
        path: path.to_path_buf(),
        what,
    };
    let cert_pem = read("--tls-cert", cert)?;
    let chain = CertificateDer::pem_slice_iter(&cert_pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| {
            pem(
                "--tls-cert",
                cert,
                format!("expected PEM certificates: {e}"),
            )
        })?;
    if chain.is_empty() {
        return Err(pem(
            "--tls-cert",
            cert,
            "expected at least one PEM certificate (-----BEGIN CERTIFICATE-----), found none"
                .into(),
        ));
    }
    let key_pem = read("--tls-key", key)?;
    let private_key = PrivateKeyDer::from_pem_slice(&key_pem).map_err(|e| {
        pem(
            "--tls-key",
            key,
            format!("expected a PEM private key (PKCS #8, PKCS #1 or SEC1): {e}"),
        )
    })?;
    // rustls marks ring's provider deprecated because ring has no post-quantum key exchange
    // (X25519MLKEM768); it is used all the same for its build (no cmake, a fraction of
    // aws-lc's compile time). The key exchange is X25519 or ECDHE over P-256/P-384.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let pair = |source| TlsError::Pair {
        cert: cert.to_path_buf(),
        key: key.to_path_buf(),
        source,
    };
    let mut config = ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(pair)?
        .with_no_client_auth()
        .with_single_cert(chain, private_key)
        .map_err(pair)?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(Arc::new(config))
}

/// A listener whose connections are TLS streams, handshaken off the accept loop.
#[derive(Debug)]
pub struct TlsListener {
    ready: mpsc::Receiver<(TlsStream<TcpStream>, SocketAddr)>,
    local: SocketAddr,
    failed: Arc<AtomicU64>,
}

impl TlsListener {
    /// Accepts on `tcp` and handshakes with `config`. Needs a tokio runtime.
    pub fn new(tcp: TcpListener, config: Arc<ServerConfig>) -> std::io::Result<TlsListener> {
        let local = tcp.local_addr()?;
        let (sender, ready) = mpsc::channel(READY_QUEUE);
        let failed = Arc::new(AtomicU64::new(0));
        tokio::spawn(accept_loop(
            tcp,
            TlsAcceptor::from(config),
            sender,
            Arc::clone(&failed),
        ));
        Ok(TlsListener {
            ready,
            local,
            failed,
        })
    }

    /// Connections whose handshake failed or timed out so far.
    pub fn failed_handshakes(&self) -> Arc<AtomicU64> {
        Arc::clone(&self.failed)
    }
}

/// Accepts until the listener is dropped; each handshake in a task of its own.
async fn accept_loop(
    tcp: TcpListener,
    acceptor: TlsAcceptor,
    ready: mpsc::Sender<(TlsStream<TcpStream>, SocketAddr)>,
    failed: Arc<AtomicU64>,
) {
    loop {
        let accepted = tokio::select! {
            accepted = tcp.accept() => accepted,
            () = ready.closed() => return,
        };
        let (stream, peer) = match accepted {
            Ok(accepted) => accepted,
            Err(error) => {
                // Out of file descriptors and the like: wait rather than spin.
                tracing::warn!(%error, "TCP accept failed");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        let (acceptor, ready, failed) = (acceptor.clone(), ready.clone(), Arc::clone(&failed));
        tokio::spawn(async move {
            match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(stream)).await {
                Ok(Ok(tls)) => {
                    let _ = ready.send((tls, peer)).await;
                }
                Ok(Err(error)) => {
                    failed.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!(%error, %peer, "TLS handshake failed");
                }
                Err(_) => {
                    failed.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!(%peer, "TLS handshake timed out");
                }
            }
        });
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = TlsStream<TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match self.ready.recv().await {
            Some(connection) => connection,
            // The accept loop ends only once this listener is gone.
            None => std::future::pending().await,
        }
    }

    fn local_addr(&self) -> std::io::Result<SocketAddr> {
        Ok(self.local)
    }
}
