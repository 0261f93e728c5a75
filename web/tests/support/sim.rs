//! `ncs sim FILE --serve ADDR` as a user starts it: the `ncs` binary in a process group of its
//! own (it starts `ncs-web`, which joins the group), its standard output read line by line on a
//! thread, the group killed when the value drops, whatever happened.
//!
//! The `ncs` binary is the one beside this package's `ncs-web` (the same target directory);
//! when it is not built yet it is built there first (`cargo build -p ncs --bin ncs`).

use std::io::{BufRead as _, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use ncs_web::store::Store;
use ncs_web_core::{Level, Time};

/// The `ncs-web` binary of this package.
pub fn ncs_web() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_ncs-web"))
}

/// The `ncs` binary beside it, built if missing.
pub fn ncs() -> PathBuf {
    static BUILT: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    BUILT
        .get_or_init(|| {
            let path = ncs_web().with_file_name("ncs");
            if !path.is_file() {
                let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
                let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
                let status = Command::new(cargo)
                    .args(["build", "--quiet", "-p", "ncs", "--bin", "ncs"])
                    .current_dir(root)
                    .status()
                    .expect("cargo runs");
                assert!(status.success(), "cargo build -p ncs --bin ncs: {status}");
            }
            assert!(path.is_file(), "no {}", path.display());
            path
        })
        .clone()
}

/// A user store with `ann` (operator) and `root` (administrator), `password` for both.
pub fn store_with_users(path: &Path, password: &str) {
    let store = Store::open(path).unwrap();
    for (name, level) in [("ann", Level::Operator), ("root", Level::Admin)] {
        store
            .add_user(name, level, password, Time::from_millis(0))
            .unwrap();
    }
}

/// A running `ncs sim --serve`.
pub struct SimServe {
    child: Child,
    lines: mpsc::Receiver<String>,
    /// Every line it printed so far.
    pub printed: Vec<String>,
    /// The page's URL (`http://ADDR/`).
    pub url: String,
    /// The service's address.
    pub web: std::net::SocketAddr,
}

impl SimServe {
    /// Starts `ncs sim FILE --serve 127.0.0.1:0 --db DB --out OUT ARGS...` and waits (at most
    /// `wait`) for the URL it prints.
    pub fn start(file: &Path, db: &Path, out: &Path, args: &[&str], wait: Duration) -> SimServe {
        use std::os::unix::process::CommandExt as _;
        let mut child = Command::new(ncs())
            .arg("sim")
            .arg(file)
            .args(["--serve", "127.0.0.1:0", "--db"])
            .arg(db)
            .arg("--out")
            .arg(out)
            .args(args)
            .env("NCS_WEB", ncs_web())
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .process_group(0)
            .spawn()
            .expect("ncs starts");
        let stdout = child.stdout.take().unwrap();
        let (send, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if send.send(line).is_err() {
                    break;
                }
            }
        });
        let mut sim = SimServe {
            child,
            lines,
            printed: Vec::new(),
            url: String::new(),
            web: "127.0.0.1:0".parse().unwrap(),
        };
        let line = sim.wait_line("serving run ", wait);
        let url = line
            .split_whitespace()
            .find(|w| w.starts_with("http://"))
            .unwrap()
            .to_string();
        sim.web = url
            .trim_start_matches("http://")
            .trim_end_matches('/')
            .parse()
            .unwrap();
        sim.url = url;
        sim
    }

    /// Waits (at most `wait`) for a printed line containing `want`; returns it.
    pub fn wait_line(&mut self, want: &str, wait: Duration) -> String {
        if let Some(line) = self.printed.iter().find(|l| l.contains(want)) {
            return line.clone();
        }
        let deadline = Instant::now() + wait;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.printed.push(line.clone());
                    if line.contains(want) {
                        return line;
                    }
                }
                Err(_) => panic!(
                    "ncs sim --serve printed no {want:?} within {wait:?} ({:?}); so far:\n{}",
                    self.child.try_wait(),
                    self.printed.join("\n")
                ),
            }
        }
    }

    /// Ctrl-C as a terminal gives it: SIGINT to the process group.
    pub fn interrupt(&self) {
        signal_group(self.child.id(), "INT");
    }

    /// Waits (at most `wait`) for `ncs` to end.
    pub fn wait_exit(&mut self, wait: Duration) -> ExitStatus {
        let deadline = Instant::now() + wait;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                while let Ok(line) = self.lines.try_recv() {
                    self.printed.push(line);
                }
                return status;
            }
            assert!(Instant::now() < deadline, "ncs sim did not end in {wait:?}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

/// `kill -SIGNAL -PGID` through the shell's built-in kill (no procps needed).
fn signal_group(group: u32, signal: &str) {
    let _ = Command::new("sh")
        .arg("-c")
        .arg(format!("kill -{signal} -{group}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
}

impl Drop for SimServe {
    fn drop(&mut self) {
        // The group: ncs and the ncs-web it started, whichever is still there.
        signal_group(self.child.id(), "KILL");
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One HTTP/1.1 request with a JSON body on a new loopback connection; the status, the
/// session cookie if one was set, and the JSON body (null when it is not JSON).
pub async fn http(
    web: std::net::SocketAddr,
    method: &str,
    path: &str,
    cookie: Option<&str>,
    body: serde_json::Value,
    wait: Duration,
) -> (u16, Option<String>, serde_json::Value) {
    use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
    let mut stream = tokio::net::TcpStream::connect(web).await.unwrap();
    let body = body.to_string();
    let mut request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {web}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n",
        body.len()
    );
    if let Some(cookie) = cookie {
        request.push_str(&format!("Cookie: {cookie}\r\n"));
    }
    request.push_str("\r\n");
    request.push_str(&body);
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut response = Vec::new();
    tokio::time::timeout(wait, stream.read_to_end(&mut response))
        .await
        .expect("the service answers")
        .unwrap();
    let text = String::from_utf8(response).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    let status = head.split(' ').nth(1).unwrap().parse().unwrap();
    let cookie = head
        .lines()
        .find_map(|l| {
            let (name, value) = l.split_once(':')?;
            name.eq_ignore_ascii_case("set-cookie")
                .then(|| value.trim().split(';').next().unwrap().to_string())
        })
        .filter(|c| !c.ends_with('='));
    let body = serde_json::from_str(body).unwrap_or(serde_json::Value::Null);
    (status, cookie, body)
}
