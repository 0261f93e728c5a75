//! Live control over HTTP on loopback: stats as JSON and Prometheus text, and profile changes
//! while the relay runs.
//!
//! HTTP rather than a custom UDP or TCP protocol because its two consumers already speak it:
//! `curl` (people, scripts, the launcher) and Prometheus, whose text format is scraped over
//! HTTP. One request per connection (`Connection: close`) keeps the server a single thread of
//! about a hundred lines; it binds loopback only, since anyone who can reach it can change the
//! network under a running experiment.
//!
//! | request | effect |
//! |---|---|
//! | `GET /stats` | every counter as JSON ([`super::RelaySnapshot`]) |
//! | `GET /metrics` | the same as Prometheus text |
//! | `GET /flows/NAME/DIR/profile` | the profile in force, as TOML (`DIR`: `forward` or `reverse`) |
//! | `PUT /flows/NAME/DIR/profile` | replace it with the TOML body (a profile, as in `[network.uplink.profile]`) |
//! | `PUT /flows/NAME/DIR/juggle` | set the bounce count (body: a number) |
//! | `POST /reload` | re-read the experiment file, as `SIGHUP` does |
//!
//! Errors answer 400 (bad body, with the parser's message naming the key), 404 (unknown flow
//! or path) or 405, never a dropped connection. The request parser is sans-IO
//! ([`parse_request`]) and bounded: 16 KiB of headers, 1 MiB of body.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::time::Duration;

use super::config::DaemonError;
use super::forwarder::RelayHandle;
use super::hop_header::Direction;
use netem_relay::Profile;

const MAX_HEAD: usize = 16 << 10;
const MAX_BODY: usize = 1 << 20;

/// One HTTP request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request {
    /// `GET`, `PUT`, ...
    pub method: String,
    /// The path, without any query.
    pub path: String,
    /// The body (`Content-Length` bytes).
    pub body: Vec<u8>,
}

/// Why a request could not be parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum HttpError {
    /// Headers or body over the limits.
    #[error("request too large")]
    TooLarge,
    /// Not HTTP/1.x as this server understands it.
    #[error("malformed request: {0}")]
    Malformed(&'static str),
}

/// Parses a request from the bytes read so far: `Ok(None)` if more are needed.
pub fn parse_request(buf: &[u8]) -> Result<Option<Request>, HttpError> {
    let Some(head_end) = buf.windows(4).position(|w| w == b"\r\n\r\n") else {
        return if buf.len() > MAX_HEAD {
            Err(HttpError::TooLarge)
        } else {
            Ok(None)
        };
    };
    if head_end > MAX_HEAD {
        return Err(HttpError::TooLarge);
    }
    let head = std::str::from_utf8(&buf[..head_end]).map_err(|_| HttpError::Malformed("utf-8"))?;
    let mut lines = head.split("\r\n");
    let mut request_line = lines.next().unwrap_or_default().split(' ');
    let method = request_line.next().unwrap_or_default();
    let target = request_line.next().unwrap_or_default();
    let version = request_line.next().unwrap_or_default();
    if method.is_empty() || !target.starts_with('/') || !version.starts_with("HTTP/1.") {
        return Err(HttpError::Malformed("request line"));
    }
    let mut length = 0usize;
    for line in lines {
        let (name, value) = line
            .split_once(':')
            .ok_or(HttpError::Malformed("header line"))?;
        if name.trim().eq_ignore_ascii_case("content-length") {
            length = value
                .trim()
                .parse()
                .map_err(|_| HttpError::Malformed("content-length"))?;
        } else if name.trim().eq_ignore_ascii_case("transfer-encoding") {
            return Err(HttpError::Malformed("chunked bodies are not supported"));
        }
    }
    if length > MAX_BODY {
        return Err(HttpError::TooLarge);
    }
    let body_start = head_end + 4;
    if buf.len() < body_start + length {
        return Ok(None);
    }
    let path = target.split('?').next().unwrap_or(target);
    Ok(Some(Request {
        method: method.to_owned(),
        path: path.to_owned(),
        body: buf[body_start..body_start + length].to_vec(),
    }))
}

/// A response.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Response {
    /// Status code.
    pub status: u16,
    /// `Content-Type`.
    pub content_type: &'static str,
    /// Body.
    pub body: String,
}

impl Response {
    fn text(status: u16, body: impl Into<String>) -> Self {
        let mut body = body.into();
        if !body.ends_with('\n') {
            body.push('\n');
        }
        Response {
            status,
            content_type: "text/plain; charset=utf-8",
            body,
        }
    }

    /// The bytes on the wire.
    pub fn to_bytes(&self) -> Vec<u8> {
        let reason = match self.status {
            200 => "OK",
            202 => "Accepted",
            400 => "Bad Request",
            404 => "Not Found",
            405 => "Method Not Allowed",
            413 => "Payload Too Large",
            _ => "Internal Server Error",
        };
        let mut out = format!(
            "HTTP/1.1 {} {reason}\r\nContent-Type: {}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
            self.status,
            self.content_type,
            self.body.len()
        )
        .into_bytes();
        out.extend_from_slice(self.body.as_bytes());
        out
    }
}

/// Answers one request.
pub fn route(handle: &RelayHandle, request: &Request) -> Response {
    let parts: Vec<&str> = request.path.trim_matches('/').split('/').collect();
    let method = request.method.as_str();
    match (method, parts.as_slice()) {
        ("GET", ["stats"]) => match serde_json::to_string_pretty(&handle.snapshot()) {
            Ok(json) => Response {
                status: 200,
                content_type: "application/json",
                body: json + "\n",
            },
            Err(e) => Response::text(500, e.to_string()),
        },
        ("GET", ["metrics"]) => Response {
            status: 200,
            content_type: "text/plain; version=0.0.4; charset=utf-8",
            body: super::metrics::render(&handle.snapshot()),
        },
        ("POST", ["reload"]) => {
            handle.request_reload();
            Response::text(202, "reload requested")
        }
        (_, ["flows", flow, dir, what @ ("profile" | "juggle")]) => {
            let direction = match *dir {
                "forward" => Direction::Forward,
                "reverse" => Direction::Reverse,
                _ => return Response::text(404, "direction must be `forward` or `reverse`"),
            };
            let body = String::from_utf8_lossy(&request.body);
            let result = match (method, *what) {
                ("GET", "profile") => {
                    return match handle.profile(flow, direction) {
                        Ok(p) => match toml::to_string(&p) {
                            Ok(text) => Response::text(200, text),
                            Err(e) => Response::text(500, e.to_string()),
                        },
                        Err(e) => Response::text(404, e.to_string()),
                    };
                }
                ("PUT", "profile") => match Profile::from_toml_str(&body) {
                    Ok(profile) => handle.set_profile(flow, direction, profile),
                    Err(e) => return Response::text(400, e.to_string()),
                },
                ("PUT", "juggle") => match body.trim().parse::<u32>() {
                    Ok(n) => handle.set_juggle(flow, direction, n),
                    Err(_) => return Response::text(400, "juggle: expected a whole number"),
                },
                _ => return Response::text(405, "use GET or PUT"),
            };
            match result {
                Ok(()) => Response::text(200, "ok"),
                Err(e @ DaemonError::UnknownFlow(_)) => Response::text(404, e.to_string()),
                Err(e) => Response::text(400, e.to_string()),
            }
        }
        ("GET" | "PUT" | "POST", _) => Response::text(404, "no such resource; try /stats"),
        _ => Response::text(405, "method not allowed"),
    }
}

/// Binds the control listener; only loopback addresses are accepted.
pub(crate) fn bind(addr: SocketAddr) -> Result<(TcpListener, SocketAddr), DaemonError> {
    if !addr.ip().is_loopback() {
        return Err(DaemonError::Config {
            key: "control".into(),
            reason: format!(
                "{addr} is not a loopback address (the control socket changes the network: keep it local)"
            ),
        });
    }
    let listener = TcpListener::bind(addr).map_err(|source| DaemonError::Socket {
        what: format!("binding the control socket {addr}"),
        source,
    })?;
    listener
        .set_nonblocking(true)
        .map_err(|source| DaemonError::Socket {
            what: "control socket non-blocking".into(),
            source,
        })?;
    let bound = listener
        .local_addr()
        .map_err(|source| DaemonError::Socket {
            what: "control socket address".into(),
            source,
        })?;
    Ok((listener, bound))
}

/// Serves until the relay shuts down.
pub(crate) fn serve(listener: TcpListener, handle: &RelayHandle) {
    while !handle.is_shutting_down() {
        match listener.accept() {
            Ok((stream, _)) => {
                if let Err(error) = answer(stream, handle) {
                    tracing::debug!(%error, "Control connection failed");
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(error) => {
                tracing::warn!(%error, "Control socket accept failed");
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
}

fn answer(mut stream: TcpStream, handle: &RelayHandle) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(Duration::from_secs(2)))?;
    stream.set_write_timeout(Some(Duration::from_secs(2)))?;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    let response = loop {
        match parse_request(&buf) {
            Ok(Some(request)) => break route(handle, &request),
            Ok(None) => {}
            Err(HttpError::TooLarge) => break Response::text(413, "request too large"),
            Err(e) => break Response::text(400, e.to_string()),
        }
        let n = stream.read(&mut chunk)?;
        if n == 0 {
            return Ok(());
        }
        buf.extend_from_slice(&chunk[..n]);
    };
    stream.write_all(&response.to_bytes())?;
    stream.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_put_with_body_and_waits_for_the_rest() {
        let full = b"PUT /flows/uplink/forward/profile?x=1 HTTP/1.1\r\nHost: a\r\nContent-Length: 5\r\n\r\nhello";
        for n in 0..full.len() {
            assert_eq!(parse_request(&full[..n]), Ok(None), "{n}");
        }
        let r = parse_request(full).unwrap().unwrap();
        assert_eq!(r.method, "PUT");
        assert_eq!(r.path, "/flows/uplink/forward/profile");
        assert_eq!(r.body, b"hello");
    }

    #[test]
    fn rejects_garbage_and_oversize() {
        assert!(matches!(
            parse_request(b"hello\r\n\r\n"),
            Err(HttpError::Malformed(_))
        ));
        assert!(matches!(
            parse_request(b"GET / HTTP/1.1\r\nContent-Length: x\r\n\r\n"),
            Err(HttpError::Malformed(_))
        ));
        assert_eq!(
            parse_request(b"GET / HTTP/1.1\r\nContent-Length: 99999999\r\n\r\n"),
            Err(HttpError::TooLarge)
        );
        assert_eq!(
            parse_request(&[b'a'; MAX_HEAD + 1]),
            Err(HttpError::TooLarge)
        );
    }

    #[test]
    fn response_has_length_and_close() {
        let bytes = Response::text(200, "ok").to_bytes();
        let text = String::from_utf8(bytes).unwrap();
        assert!(text.starts_with("HTTP/1.1 200 OK\r\n"));
        assert!(text.contains("Content-Length: 3\r\n"));
        assert!(text.ends_with("\r\n\r\nok\n"));
    }
}
