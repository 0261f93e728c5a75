//! `ncs-web serve --tls-cert --tls-key`: HTTPS and `wss://` with a self-signed certificate
//! made at test time (rcgen), the `Secure` cookie, plain HTTP refused on the TLS port, and
//! the errors of a missing or bad certificate or key.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use futures_util::StreamExt as _;
use rustls_pki_types::{CertificateDer, ServerName};
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio::net::TcpStream;
use tokio_rustls::TlsConnector;
use tokio_rustls::client::TlsStream;

const PASSWORD: &str = "correct horse battery";

fn ncs_web() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ncs-web"))
}

/// A scratch directory with a store holding `ann` and a certificate for `localhost` with its
/// key; returns the certificate's DER too.
struct Scratch {
    dir: tempfile::TempDir,
    cert: PathBuf,
    key: PathBuf,
    db: PathBuf,
    der: CertificateDer<'static>,
}

fn scratch() -> Scratch {
    let dir = tempfile::tempdir().unwrap();
    let certified = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    let cert = dir.path().join("cert.pem");
    let key = dir.path().join("key.pem");
    std::fs::write(&cert, certified.cert.pem()).unwrap();
    std::fs::write(&key, certified.signing_key.serialize_pem()).unwrap();
    let db = dir.path().join("web.sqlite");
    let password = dir.path().join("pw");
    std::fs::write(&password, format!("{PASSWORD}\n")).unwrap();
    let out = ncs_web()
        .args(["user", "add", "ann", "--level", "1", "--password-file"])
        .arg(&password)
        .arg("--db")
        .arg(&db)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let der = certified.cert.der().clone();
    Scratch {
        dir,
        cert,
        key,
        db,
        der,
    }
}

/// The service, killed when dropped.
struct Service(Child);

impl Drop for Service {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `serve` over TLS; returns it and the URL it printed.
fn serve_tls(s: &Scratch) -> (Service, String) {
    let mut child = ncs_web()
        .args(["serve", "--listen", "127.0.0.1:0", "--db"])
        .arg(&s.db)
        .arg("--tls-cert")
        .arg(&s.cert)
        .arg("--tls-key")
        .arg(&s.key)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let service = Service(child);
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line).unwrap();
    (service, line.trim().to_string())
}

/// A TLS connection to `addr` that trusts `der` only.
async fn connect(addr: &str, der: &CertificateDer<'static>) -> TlsStream<TcpStream> {
    let mut roots = rustls::RootCertStore::empty();
    roots.add(der.clone()).unwrap();
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    let tcp = TcpStream::connect(addr).await.unwrap();
    let name = ServerName::try_from("localhost").unwrap();
    TlsConnector::from(Arc::new(config))
        .connect(name, tcp)
        .await
        .unwrap()
}

/// One HTTP/1.1 request over `stream` (closed after it); the whole response.
async fn request<S>(mut stream: S, head: &str, body: &str) -> String
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    let text = format!(
        "{head}\r\nHost: localhost\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\
         Connection: close\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(text.as_bytes()).await.unwrap();
    let mut response = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(10), stream.read_to_end(&mut response))
        .await
        .expect("an answer within 10 s");
    String::from_utf8_lossy(&response).into_owned()
}

#[tokio::test]
async fn https_logs_in_with_a_secure_cookie_and_wss_serves_the_session() {
    let s = scratch();
    let (_service, url) = serve_tls(&s);
    let addr = url
        .strip_prefix("https://")
        .unwrap_or_else(|| panic!("an https URL, got {url:?}"))
        .trim_end_matches('/')
        .to_string();
    let login = format!(r#"{{"user":"ann","password":"{PASSWORD}"}}"#);
    let response = request(
        connect(&addr, &s.der).await,
        "POST /api/login HTTP/1.1",
        &login,
    )
    .await;
    assert!(response.starts_with("HTTP/1.1 200"), "{response}");
    let cookie_line = response
        .lines()
        .find(|l| l.to_ascii_lowercase().starts_with("set-cookie:"))
        .unwrap_or_else(|| panic!("no cookie: {response}"));
    let attributes: Vec<&str> = cookie_line.split(';').map(str::trim).collect();
    assert!(attributes.contains(&"Secure"), "{cookie_line}");
    assert!(attributes.contains(&"HttpOnly"), "{cookie_line}");
    let cookie = cookie_line
        .split_once(':')
        .unwrap()
        .1
        .split(';')
        .next()
        .unwrap()
        .trim()
        .to_string();

    // The session over HTTPS.
    let status = request(
        connect(&addr, &s.der).await,
        &format!("GET /api/status HTTP/1.1\r\nCookie: {cookie}"),
        "",
    )
    .await;
    assert!(status.starts_with("HTTP/1.1 200"), "{status}");
    assert!(status.contains("\"user\":\"ann\""), "{status}");

    // /ws over the same TLS: the Foxglove server greets with serverInfo.
    let mut ws_request =
        tokio_tungstenite::tungstenite::client::IntoClientRequest::into_client_request(
            "wss://localhost/ws",
        )
        .unwrap();
    let headers = ws_request.headers_mut();
    headers.insert("Cookie", cookie.parse().unwrap());
    headers.insert(
        "Sec-WebSocket-Protocol",
        "foxglove.websocket.v1".parse().unwrap(),
    );
    let (mut socket, reply) =
        tokio_tungstenite::client_async(ws_request, connect(&addr, &s.der).await)
            .await
            .unwrap();
    assert_eq!(reply.status(), 101);
    let first = tokio::time::timeout(Duration::from_secs(10), socket.next())
        .await
        .expect("serverInfo within 10 s")
        .unwrap()
        .unwrap();
    assert!(
        first.to_text().unwrap().contains("\"serverInfo\""),
        "{first:?}"
    );
}

#[tokio::test]
async fn plain_http_to_the_tls_port_gets_no_answer_and_the_service_stays_up() {
    let s = scratch();
    let (_service, url) = serve_tls(&s);
    let addr = url
        .strip_prefix("https://")
        .unwrap()
        .trim_end_matches('/')
        .to_string();
    let plain = TcpStream::connect(&addr).await.unwrap();
    let response = request(plain, "GET /api/status HTTP/1.1", "").await;
    assert!(!response.contains("HTTP/1.1"), "{response:?}");
    // A client that does not trust the certificate fails its handshake, and the service still
    // answers one that does.
    let config = rustls::ClientConfig::builder_with_provider(Arc::new({
        #[allow(deprecated)]
        rustls::crypto::ring::default_provider()
    }))
    .with_safe_default_protocol_versions()
    .unwrap()
    .with_root_certificates(rustls::RootCertStore::empty())
    .with_no_client_auth();
    let tcp = TcpStream::connect(&addr).await.unwrap();
    let name = ServerName::try_from("localhost").unwrap();
    assert!(
        TlsConnector::from(Arc::new(config))
            .connect(name, tcp)
            .await
            .is_err()
    );
    let status = request(connect(&addr, &s.der).await, "GET /api/status HTTP/1.1", "").await;
    assert!(status.starts_with("HTTP/1.1 401"), "{status}");
}

/// `serve` with `--tls-cert cert --tls-key key`: its exit and standard error.
fn refused(s: &Scratch, cert: &Path, key: &Path) -> String {
    let out = ncs_web()
        .args(["serve", "--listen", "127.0.0.1:0", "--db"])
        .arg(&s.db)
        .arg("--tls-cert")
        .arg(cert)
        .arg("--tls-key")
        .arg(key)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(out.stdout.is_empty(), "no URL printed");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_missing_or_bad_certificate_or_key_is_an_error_naming_the_file() {
    let s = scratch();
    let missing = s.dir.path().join("missing.pem");
    let garbage = s.dir.path().join("garbage.pem");
    std::fs::write(&garbage, "not a PEM file\n").unwrap();
    let other = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    let other_key = s.dir.path().join("other-key.pem");
    std::fs::write(&other_key, other.signing_key.serialize_pem()).unwrap();
    let cases: [(&Path, &Path, String); 5] = [
        (
            &missing,
            &s.key,
            format!("--tls-cert {}", missing.display()),
        ),
        (
            &s.cert,
            &missing,
            format!("--tls-key {}", missing.display()),
        ),
        (
            &garbage,
            &s.key,
            format!(
                "--tls-cert {}: expected at least one PEM certificate",
                garbage.display()
            ),
        ),
        (
            &s.cert,
            &garbage,
            format!(
                "--tls-key {}: expected a PEM private key",
                garbage.display()
            ),
        ),
        (
            &s.cert,
            &other_key,
            format!("--tls-key {}", other_key.display()),
        ),
    ];
    for (cert, key, expected) in cases {
        let stderr = refused(&s, cert, key);
        assert!(
            stderr.contains(&expected),
            "expected {expected:?} in {stderr}"
        );
    }
    // One without the other is refused by the parser.
    let out = ncs_web()
        .args(["serve", "--listen", "127.0.0.1:0", "--tls-cert"])
        .arg(&s.cert)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--tls-key"));
}
