//! The page in a real browser: headless Chromium driven over WebDriver (`chromedriver`),
//! against the service on a loopback port with a scratch store, its run-control packets
//! received on a loopback UDP socket and decoded there with the controller's own codec (key,
//! sender, freshness and replay checks), so each scenario checks what arrived.
//!
//! Ignored by default (they need Debian's `chromium` and `chromium-driver`):
//!
//! ```sh
//! cargo test -p ncs-web --test browser -- --ignored
//! NCS_WEB_SCREENSHOTS=docs/img cargo test -p ncs-web --test browser -- --ignored screenshot
//! ```
//!
//! `NCS_CHROMEDRIVER` and `NCS_CHROMIUM` override the programs' paths. The scenarios run one
//! at a time (each starts its own service, chromedriver and browsers); every wait is bounded,
//! and chromedriver with its browsers is killed on every path, panics included.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use controller_node::ControllerNode;
use controller_node::node::{DropReason, Handled};
use fantoccini::key::Key as Keyboard;
use fantoccini::{Client, ClientBuilder, Locator};
use ncs_experiment::{Experiment, Role, Target};
use ncs_protocol::time::RefTime;
use ncs_protocol::{BUFFER_LEN, CommandAction, Key, Message, RunControl};
use ncs_runtime::clock::now_local;
use ncs_web::plant::{CommandClient, CommandLink, LawInfo};
use ncs_web::service::{App, PlantAccess, ServiceConfig, SystemClock, serve};
use ncs_web::store::Store;
use ncs_web_core::{Level, Time};
use serde_json::{Value, json};
use support::PASSWORD;
use support::sim::SimServe;
/// The longest any one wait may take.
const WAIT: Duration = Duration::from_secs(15);

/// One scenario at a time: each starts a browser or two on a 2-core machine.
static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

// ------------------------------------------------------------------ the node's side

/// What the controller core took and its codec refused on the command socket.
#[derive(Debug, Default)]
struct Arrivals {
    accepted: Vec<RunControl>,
    refused: Vec<String>,
    /// The set-points the core applied, newest last.
    set_points: Vec<Vec<f64>>,
}

/// A UDP socket handing every datagram to the real controller core (its codec: key, sender,
/// freshness, replay), on its own thread, which sends the core's acknowledgements back as
/// the controller daemon's receive thread does.
struct Receiver {
    address: SocketAddr,
    arrivals: Arc<Mutex<Arrivals>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Receiver {
    fn start(exp: &Experiment, key: &Key) -> Receiver {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let address = socket.local_addr().unwrap();
        let mut node = ControllerNode::new(
            &exp.controller,
            exp.codec_config(Role::Controller, Some(key)),
            exp.run.period,
        )
        .unwrap();
        let arrivals = Arc::new(Mutex::new(Arrivals::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let arrivals = Arc::clone(&arrivals);
            let stop = Arc::clone(&stop);
            let key = key.clone();
            std::thread::spawn(move || {
                let mut buf = [0u8; BUFFER_LEN];
                let mut ack = [0u8; BUFFER_LEN];
                while !stop.load(Ordering::Relaxed) {
                    let Ok((len, from)) = socket.recv_from(&mut buf) else {
                        continue;
                    };
                    let now = RefTime::from_nanos(now_local().as_nanos());
                    let mut arrivals = arrivals.lock().unwrap();
                    let bytes = &buf[..len];
                    let command = ncs_protocol::decode_packet(bytes, Some(&key))
                        .ok()
                        .map(|(_, message)| message);
                    match node.handle_datagram(now, bytes) {
                        Ok(Handled::Command { command, .. }) => arrivals.accepted.push(command),
                        Ok(Handled::Supervisory { applied: true, .. }) => {
                            if let Some(Message::Command(ncs_protocol::Command {
                                action: CommandAction::SetReference { values },
                                ..
                            })) = command
                            {
                                arrivals.set_points.push(values);
                            }
                        }
                        Ok(_) | Err(DropReason::CommandRefused { .. }) => {}
                        Err(error) => arrivals.refused.push(error.to_string()),
                    }
                    while let Some(Ok(len)) = node
                        .poll_run_control_ack(now, &mut ack)
                        .or_else(|| node.poll_command_ack(now, &mut ack))
                    {
                        socket.send_to(&ack[..len], from).unwrap();
                    }
                }
            })
        };
        Receiver {
            address,
            arrivals,
            stop,
            thread: Some(thread),
        }
    }

    fn set_points(&self) -> Vec<Vec<f64>> {
        self.arrivals.lock().unwrap().set_points.clone()
    }

    fn accepted(&self) -> Vec<RunControl> {
        self.arrivals.lock().unwrap().accepted.clone()
    }

    /// Waits until `count` commands have been accepted in all; returns them.
    async fn wait_for(&self, count: usize) -> Vec<RunControl> {
        let deadline = Instant::now() + WAIT;
        loop {
            let accepted = self.accepted();
            if accepted.len() >= count || Instant::now() > deadline {
                let refused = &self.arrivals.lock().unwrap().refused;
                assert!(
                    refused.is_empty(),
                    "the controller's codec refused {refused:?}"
                );
                assert!(
                    accepted.len() >= count,
                    "{count} commands expected, {} arrived: {accepted:?}",
                    accepted.len()
                );
                return accepted;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

impl Drop for Receiver {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

// ------------------------------------------------------------------ the service

/// The service on a loopback port with a scratch store: `ann` and `bob` operators, `root`
/// administrator; commands to the [`Receiver`].
struct Service {
    web: SocketAddr,
    receiver: Receiver,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    server: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

impl Service {
    async fn start(dir: &Path) -> Service {
        let key = Key::from_bytes([7; 32]);
        let exp = Experiment::from_toml_str(
            "[run]\nname = \"browser-test\"\nduration = \"1s\"\n",
            "t.toml",
        )
        .unwrap();
        let receiver = Receiver::start(&exp, &key);
        let store = Store::open(&dir.join("web.sqlite")).unwrap();
        let t0 = Time::from_millis(0);
        for (name, level) in [
            ("ann", Level::Operator),
            ("bob", Level::Operator),
            ("root", Level::Admin),
        ] {
            store.add_user(name, level, PASSWORD, t0).unwrap();
        }
        let targets = vec![Target {
            node: exp.nodes.node(Role::Controller).id,
            address: receiver.address,
        }];
        let commands = CommandClient::new(&exp, Some(&key), receiver.address).unwrap();
        let link = CommandLink::new(
            exp.run.effective_run_id(),
            Some(key),
            exp.run.period,
            targets,
        )
        .unwrap()
        .with_names(["controller".to_string()]);
        let plant = PlantAccess {
            law: Some(LawInfo::from_experiment(&exp).unwrap()),
            link: Some(link),
            commands: Some(commands),
        };
        let config = ServiceConfig {
            plant: exp.run.name.clone(),
            ..ServiceConfig::default()
        };
        let app = App::new(store, config, Arc::new(SystemClock), plant).unwrap();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let web = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(serve(listener, app, async {
            let _ = stopped.await;
        }));
        Service {
            web,
            receiver,
            stop: Some(stop),
            server: Some(server),
        }
    }

    fn url(&self) -> String {
        format!("http://{}/", self.web)
    }

    /// One JSON request outside the browser (to set the scene); returns the status, the
    /// session cookie if one was set, and the body.
    async fn http(
        &self,
        method: &str,
        path: &str,
        cookie: Option<&str>,
        body: Value,
    ) -> (u16, Option<String>, Value) {
        support::sim::http(self.web, method, path, cookie, body, WAIT).await
    }

    async fn login(&self, user: &str) -> String {
        let (status, cookie, body) = self
            .http(
                "POST",
                "/api/login",
                None,
                json!({ "user": user, "password": PASSWORD }),
            )
            .await;
        assert_eq!(status, 200, "{body}");
        cookie.unwrap()
    }

    async fn shut_down(mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(server) = self.server.take() {
            tokio::time::timeout(WAIT, server)
                .await
                .expect("the service stops")
                .unwrap()
                .unwrap();
        }
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        if let Some(server) = self.server.take() {
            server.abort();
        }
    }
}

// ------------------------------------------------------------------ the browser

fn program(variable: &str, default: &str) -> PathBuf {
    std::env::var_os(variable).map_or_else(|| PathBuf::from(default), PathBuf::from)
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// chromedriver in its own process group; dropping it kills the group (chromedriver and the
/// browsers it started), whatever happened.
struct Driver {
    child: Child,
    url: String,
}

impl Driver {
    fn start(dir: &Path) -> Driver {
        use std::os::unix::process::CommandExt as _;
        let port = free_port();
        let path = program("NCS_CHROMEDRIVER", "chromedriver");
        let log = std::fs::File::create(dir.join("chromedriver.log")).unwrap();
        let child = Command::new(&path)
            .arg(format!("--port={port}"))
            // Chromium's own temporary directories go under the scratch directory too, so
            // that they are removed with it.
            .env("TMPDIR", dir)
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .process_group(0)
            .spawn()
            .unwrap_or_else(|e| {
                panic!(
                    "cannot start {} ({e}): install chromium and chromium-driver, or set \
                     NCS_CHROMEDRIVER",
                    path.display()
                )
            });
        let mut driver = Driver {
            child,
            url: format!("http://127.0.0.1:{port}"),
        };
        let deadline = Instant::now() + WAIT;
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            if let Ok(Some(status)) = driver.child.try_wait() {
                panic!(
                    "chromedriver exited with {status}: {}",
                    std::fs::read_to_string(dir.join("chromedriver.log")).unwrap_or_default()
                );
            }
            assert!(Instant::now() < deadline, "chromedriver did not listen");
            std::thread::sleep(Duration::from_millis(50));
        }
        driver
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        // The shell's built-in kill (no procps needed) signals the whole group.
        let _ = Command::new("sh")
            .arg("-c")
            .arg(format!("kill -KILL -{}", self.child.id()))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A scenario's world: the service (in process, or `ncs sim --serve`), chromedriver and the
/// scratch directory, dropped in that order (the directory holds the store and the browsers'
/// profiles).
struct World {
    service: Option<Service>,
    sim: Option<SimServe>,
    driver: Driver,
    profiles: AtomicUsize,
    browsers: Mutex<Vec<Client>>,
    dir: tempfile::TempDir,
}

impl World {
    async fn new() -> World {
        let dir = tempfile::tempdir().unwrap();
        let service = Service::start(dir.path()).await;
        World::around(Some(service), None, dir)
    }

    /// `ncs sim configs/FILE --serve 127.0.0.1:0 ARGS...` with a store of `ann` and `root`.
    async fn sim(file: &str, args: &[&str]) -> World {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("web.sqlite");
        support::sim::store_with_users(&db, PASSWORD);
        let config = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../configs")
            .join(file);
        let sim = SimServe::start(&config, &db, &dir.path().join("run"), args, WAIT);
        World::around(None, Some(sim), dir)
    }

    fn around(service: Option<Service>, sim: Option<SimServe>, dir: tempfile::TempDir) -> World {
        let driver = Driver::start(dir.path());
        World {
            service,
            sim,
            driver,
            profiles: AtomicUsize::new(0),
            browsers: Mutex::new(Vec::new()),
            dir,
        }
    }

    fn service(&self) -> &Service {
        self.service.as_ref().unwrap()
    }

    fn url(&self) -> String {
        match (&self.service, &self.sim) {
            (Some(service), _) => service.url(),
            (None, Some(sim)) => sim.url.clone(),
            (None, None) => unreachable!("a world serves something"),
        }
    }

    /// A new browser (its own profile, so its own cookies) showing the page at 1280x800.
    async fn browser(&self) -> Client {
        let n = self.profiles.fetch_add(1, Ordering::SeqCst);
        let profile = self.dir.path().join(format!("profile-{n}"));
        let mut options = json!({
            "args": [
                "--headless=new",
                "--no-sandbox",
                "--disable-dev-shm-usage",
                "--disable-gpu",
                "--no-first-run",
                // No crash handler: it would leave the process group and outlive the test.
                "--disable-crash-reporter",
                "--disable-breakpad",
                "--window-size=1280,800",
                format!("--user-data-dir={}", profile.display()),
            ],
        });
        let chromium = program("NCS_CHROMIUM", "/usr/bin/chromium");
        if chromium.exists() {
            options["binary"] = json!(chromium);
        }
        let mut capabilities = serde_json::Map::new();
        capabilities.insert("browserName".into(), json!("chrome"));
        capabilities.insert("goog:chromeOptions".into(), options);
        let connector = hyper_util::client::legacy::connect::HttpConnector::new();
        let client = tokio::time::timeout(
            WAIT,
            ClientBuilder::new(connector)
                .capabilities(capabilities)
                .connect(&self.driver.url),
        )
        .await
        .expect("a browser session within the wait")
        .unwrap_or_else(|e| {
            panic!(
                "no browser session: {e}\n{}",
                std::fs::read_to_string(self.dir.path().join("chromedriver.log"))
                    .unwrap_or_default()
            )
        });
        // --window-size is the window's; make the viewport 1280x800.
        let chrome = client
            .execute(
                "return [window.outerWidth - window.innerWidth, \
                 window.outerHeight - window.innerHeight]",
                vec![],
            )
            .await
            .unwrap();
        let [dw, dh] = [0, 1].map(|i| chrome[i].as_u64().unwrap_or(0) as u32);
        client.set_window_size(1280 + dw, 800 + dh).await.unwrap();
        client.goto(&self.url()).await.unwrap();
        self.browsers.lock().unwrap().push(client.clone());
        client
    }

    /// Closes the browsers and stops the service (the success path; `Drop` covers the rest).
    async fn finish(mut self) {
        let browsers = std::mem::take(&mut *self.browsers.lock().unwrap());
        for browser in browsers {
            let _ = tokio::time::timeout(WAIT, browser.close()).await;
        }
        if let Some(service) = self.service.take() {
            service.shut_down().await;
        }
        if let Some(mut sim) = self.sim.take() {
            // Ctrl-C: the run, if not over, is finished at full speed and ncs ends.
            sim.interrupt();
            let status = sim.wait_exit(WAIT);
            assert!(status.success(), "ncs sim --serve ended with {status}");
        }
    }
}

// ------------------------------------------------------------------ page helpers

async fn text(c: &Client, css: &str) -> String {
    match c.find(Locator::Css(css)).await {
        Ok(element) => element.text().await.unwrap_or_default(),
        Err(_) => String::new(),
    }
}

/// Waits until the element `css` shows a text containing `want`; returns that text.
async fn wait_text(c: &Client, css: &str, want: &str) -> String {
    let deadline = Instant::now() + WAIT;
    loop {
        let now = text(c, css).await;
        if now.contains(want) {
            return now;
        }
        assert!(
            Instant::now() < deadline,
            "{css} shows {now:?}, not {want:?}, after {WAIT:?}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The datagrams a main-state command's log line says were sent (`start: sent 2 datagrams;
/// ...`): one per node, and another every 20 ms to a node that had not answered yet.
fn sent_in(line: &str) -> usize {
    line.split("sent ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no datagram count in {line:?}"))
}

/// Waits for a line of the responses log containing `want`; returns it.
async fn wait_log(c: &Client, want: &str) -> String {
    let deadline = Instant::now() + WAIT;
    loop {
        let log = text(c, "#log").await;
        if let Some(line) = log.lines().find(|l| l.contains(want)) {
            return line.to_string();
        }
        assert!(
            Instant::now() < deadline,
            "no response {want:?} after {WAIT:?}; the log:\n{log}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn click(c: &Client, css: &str) {
    c.find(Locator::Css(css))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
}

async fn fill(c: &Client, css: &str, value: &str) {
    let field = c.find(Locator::Css(css)).await.unwrap();
    field.clear().await.unwrap();
    field.send_keys(value).await.unwrap();
}

async fn log_in(c: &Client, user: &str, password: &str) {
    fill(c, "#login-user", user).await;
    fill(c, "#login-password", password).await;
    click(c, "#login-submit").await;
}

async fn log_in_as(c: &Client, user: &str) {
    log_in(c, user, PASSWORD).await;
    wait_text(c, "#me", user).await;
}

/// The id of the focused element.
async fn focused(c: &Client) -> String {
    c.active_element()
        .await
        .unwrap()
        .attr("id")
        .await
        .unwrap()
        .unwrap_or_default()
}

async fn press(c: &Client, key: Keyboard) {
    c.active_element()
        .await
        .unwrap()
        .send_keys(&char::from(key).to_string())
        .await
        .unwrap();
}

// ------------------------------------------------------------------ scenarios

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs chromium and chromium-driver"]
async fn log_in_take_the_token_and_start_and_hold_reach_the_controller() {
    let _one = ONE_AT_A_TIME.lock().await;
    let world = World::new().await;
    let ann = world.browser().await;
    wait_text(&ann, "#login-title", "Log in").await;

    log_in(&ann, "ann", "not the password").await;
    wait_text(&ann, "#login-error", "wrong user name or password").await;
    log_in_as(&ann, "ann").await;
    wait_text(&ann, "#my-level", "operator").await;
    wait_text(&ann, "#plant-name", "browser-test").await;
    wait_text(&ann, "#law-name", "Law: gpc-ncs").await;
    wait_text(&ann, "#parameters", "[0, ").await;
    wait_text(
        &ann,
        "#states-hint",
        &world.service().receiver.address.to_string(),
    )
    .await;

    // Without the token: refused on the page, nothing sent.
    click(&ann, "button[data-command='start']").await;
    let line = wait_log(&ann, "start refused (403)").await;
    assert!(line.contains("token"), "{line}");

    click(&ann, "#token-request").await;
    wait_log(&ann, "token granted").await;
    wait_text(&ann, "#you", "You hold the token.").await;
    wait_text(&ann, "#holder", "ann holds the token").await;

    click(&ann, "button[data-command='start']").await;
    let line = wait_log(&ann, "start: sent ").await;
    assert!(
        line.contains("acknowledged by controller (running)"),
        "{line}"
    );
    let starts = sent_in(&line);
    let arrived = world.service().receiver.wait_for(starts).await;
    assert_eq!(arrived.len(), starts, "{arrived:?}");
    assert!(
        arrived
            .iter()
            .all(|c| matches!(c, RunControl::Start { period, .. } if period.as_nanos() > 0)),
        "{arrived:?}"
    );

    click(&ann, "button[data-command='hold']").await;
    let line = wait_log(&ann, "hold: sent ").await;
    assert!(
        line.contains("acknowledged by controller (holding)"),
        "{line}"
    );
    let holds = sent_in(&line);
    let arrived = world.service().receiver.wait_for(starts + holds).await;
    assert_eq!(
        &arrived[starts..],
        &vec![RunControl::Hold; holds],
        "{arrived:?}"
    );

    // A parameter change (the first parameter, at least 0): checked against the law's range,
    // refused with the law's message; a value in range is refused as not reaching the
    // controller yet.
    let parameter = ann
        .find(Locator::Css("#parameter-name"))
        .await
        .unwrap()
        .prop("value")
        .await
        .unwrap()
        .unwrap();
    fill(&ann, "#parameter-value", "-5").await;
    click(&ann, "#parameter-set").await;
    let line = wait_log(&ann, "set-parameter refused (422)").await;
    assert!(line.contains(&parameter), "{line}");
    fill(&ann, "#parameter-value", "0").await;
    click(&ann, "#parameter-set").await;
    wait_log(&ann, "set-parameter: acknowledged by the controller").await;
    // The parameter change travels as a supervisory command, not as run control.
    assert_eq!(world.service().receiver.accepted().len(), starts + holds);
    world.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs chromium and chromium-driver"]
async fn the_law_selector_and_the_set_point_form_reach_the_controller() {
    let _one = ONE_AT_A_TIME.lock().await;
    let world = World::new().await;
    let ann = world.browser().await;
    log_in_as(&ann, "ann").await;
    click(&ann, "#token-request").await;
    wait_text(&ann, "#you", "You hold the token.").await;
    click(&ann, "button[data-command='start']").await;
    wait_log(&ann, "acknowledged by controller (running)").await;

    // The selector lists the experiment's strategies, the running one first.
    let options = text(&ann, "#law-strategy").await;
    assert!(options.starts_with("gpc-ncs"), "{options}");
    assert!(options.contains("pid"), "{options}");
    ann.find(Locator::Css("#law-strategy option[value='pid']"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    click(&ann, "#law-set").await;
    wait_log(
        &ann,
        "set-law: acknowledged by the controller, applied from tick",
    )
    .await;

    // One field per output; a value that is not a number is refused in the page.
    let fields = ann
        .find_all(Locator::Css("#reference-fields input"))
        .await
        .unwrap();
    assert!(!fields.is_empty());
    fill(&ann, "#reference-0", "x").await;
    click(&ann, "#reference-set").await;
    wait_log(&ann, "set-reference: r[0] \"x\" is not a number").await;
    for (i, _) in fields.iter().enumerate() {
        fill(&ann, &format!("#reference-{i}"), &format!("{}.5", i + 1)).await;
    }
    click(&ann, "#reference-set").await;
    wait_log(&ann, "set-reference: acknowledged by the controller").await;
    let want: Vec<f64> = (0..fields.len()).map(|i| i as f64 + 1.5).collect();
    assert_eq!(world.service().receiver.set_points(), vec![want]);
    world.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs chromium and chromium-driver"]
async fn a_free_hour_of_the_calendar_is_booked_with_the_keyboard() {
    let _one = ONE_AT_A_TIME.lock().await;
    let world = World::new().await;
    let ann = world.browser().await;
    log_in_as(&ann, "ann").await;
    // Next week, Wednesday 10:00: always free and in the future.
    click(&ann, "#calendar-next").await;
    let cell = "#calendar td[data-day='2'][data-hour='10']";
    wait_text(&ann, cell, "").await;
    ann.find(Locator::Css(cell))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    wait_text(&ann, "#booking-message", "booked #1").await;
    wait_text(&ann, cell, "ann").await;
    // The arrow keys move to the next hour; Enter books it.
    press(&ann, Keyboard::Down).await;
    let focus = ann
        .active_element()
        .await
        .unwrap()
        .attr("aria-label")
        .await
        .unwrap()
        .unwrap_or_default();
    assert!(focus.contains("11:00") && focus.contains("free"), "{focus}");
    press(&ann, Keyboard::Enter).await;
    wait_text(&ann, "#booking-message", "booked #2").await;
    wait_text(&ann, "#calendar td[data-day='2'][data-hour='11']", "ann").await;
    let rows = text(&ann, "#bookings tbody").await;
    assert_eq!(rows.lines().count(), 2, "{rows}");
    world.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs chromium and chromium-driver"]
async fn a_released_token_goes_to_the_second_browser_and_a_non_holder_stops_the_plant() {
    let _one = ONE_AT_A_TIME.lock().await;
    let world = World::new().await;
    let ann = world.browser().await;
    let bob = world.browser().await;
    log_in_as(&ann, "ann").await;
    log_in_as(&bob, "bob").await;

    click(&ann, "#token-request").await;
    wait_text(&ann, "#you", "You hold the token.").await;
    click(&bob, "#token-request").await;
    wait_log(&bob, "you are number 1 in the queue").await;
    wait_text(&bob, "#you", "You are number 1 in the queue.").await;
    wait_text(&bob, "#holder", "ann holds the token").await;
    wait_text(&ann, "#queue", "bob, operator, waiting since").await;

    // Bob waits: his hold is refused and nothing goes out.
    click(&bob, "button[data-command='hold']").await;
    wait_log(&bob, "hold refused (403)").await;

    click(&ann, "#token-release").await;
    wait_log(&ann, "token released").await;
    // Bob's page sees it by its own polling.
    wait_text(&bob, "#you", "You hold the token.").await;
    wait_text(&ann, "#holder", "bob holds the token").await;
    wait_text(&ann, "#you", "You do not hold the token.").await;
    assert!(world.service().receiver.accepted().is_empty());

    // Ann, not holding the token, gives an emergency stop: it is sent and it arrives.
    click(&ann, "button[data-command='emergency-stop']").await;
    let stops = sent_in(&wait_log(&ann, "emergency-stop: sent ").await);
    let arrived = world.service().receiver.wait_for(stops).await;
    assert_eq!(arrived, vec![RunControl::EmergencyStop; stops]);

    // Bob, now the holder, resumes.
    click(&bob, "button[data-command='resume']").await;
    let resumes = sent_in(&wait_log(&bob, "resume: sent ").await);
    let arrived = world.service().receiver.wait_for(stops + resumes).await;
    assert_eq!(&arrived[stops..], &vec![RunControl::Resume; resumes]);
    world.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs chromium and chromium-driver"]
async fn an_overlapping_booking_is_refused_on_the_page() {
    let _one = ONE_AT_A_TIME.lock().await;
    let world = World::new().await;
    let ann = world.browser().await;
    let bob = world.browser().await;
    log_in_as(&ann, "ann").await;
    log_in_as(&bob, "bob").await;

    // Both forms start filled with the next full hour; ann books it first.
    fill(&ann, "#booking-start", "2100-01-01 10:00").await;
    fill(&ann, "#booking-end", "2100-01-01 11:00").await;
    click(&ann, "#booking-submit").await;
    wait_text(&ann, "#booking-message", "booked #").await;
    wait_text(&ann, "#bookings", "2100-01-01 10:00").await;

    fill(&bob, "#booking-start", "2100-01-01 10:30").await;
    fill(&bob, "#booking-end", "2100-01-01 11:30").await;
    click(&bob, "#booking-submit").await;
    let message = wait_text(&bob, "#booking-message", "Refused (409)").await;
    assert!(message.contains("overlap"), "{message}");
    wait_log(&bob, "booking refused (409)").await;
    // Bob's list shows ann's slot only, without a cancel button for him.
    let rows = text(&bob, "#bookings tbody").await;
    assert_eq!(rows.lines().count(), 1, "{rows}");
    assert!(rows.contains("ann"), "{rows}");
    assert!(
        bob.find(Locator::Css("#bookings button")).await.is_err(),
        "bob may not cancel ann's booking"
    );

    // A slot that is not a date is refused in the page, before any request.
    fill(&bob, "#booking-start", "tomorrow").await;
    click(&bob, "#booking-submit").await;
    wait_text(&bob, "#booking-message", "YYYY-MM-DD HH:MM").await;

    // Ann cancels hers; the booking goes.
    click(&ann, "#bookings button[data-booking]").await;
    wait_log(&ann, "cancelled").await;
    wait_text(&ann, "#bookings-empty", "No bookings.").await;
    world.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs chromium and chromium-driver"]
async fn the_keyboard_alone_logs_in_and_takes_the_token() {
    let _one = ONE_AT_A_TIME.lock().await;
    let world = World::new().await;
    let ann = world.browser().await;
    wait_text(&ann, "#login-title", "Log in").await;

    // The user name field has the focus on arrival; Tab goes to the password, then the button.
    let deadline = Instant::now() + WAIT;
    while focused(&ann).await != "login-user" {
        assert!(
            Instant::now() < deadline,
            "the user field never had the focus"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    ann.active_element()
        .await
        .unwrap()
        .send_keys("ann")
        .await
        .unwrap();
    press(&ann, Keyboard::Tab).await;
    assert_eq!(focused(&ann).await, "login-password");
    ann.active_element()
        .await
        .unwrap()
        .send_keys(PASSWORD)
        .await
        .unwrap();
    press(&ann, Keyboard::Tab).await;
    assert_eq!(focused(&ann).await, "login-submit");
    press(&ann, Keyboard::Enter).await;
    wait_text(&ann, "#me", "ann").await;

    // After the login the focus is at the top of the controls; Tab walks to the token button
    // through the main-state buttons, each with a visible focus outline.
    let deadline = Instant::now() + WAIT;
    while focused(&ann).await != "states-title" {
        assert!(
            Instant::now() < deadline,
            "the focus did not move to the controls"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let mut seen = Vec::new();
    for _ in 0..20 {
        press(&ann, Keyboard::Tab).await;
        let element = ann.active_element().await.unwrap();
        let outline = element.css_value("outline-style").await.unwrap();
        let name = match element.attr("id").await.unwrap() {
            Some(id) if !id.is_empty() => id,
            _ => element.text().await.unwrap(),
        };
        assert_ne!(outline, "none", "{name} shows no focus");
        seen.push(name.clone());
        if name == "token-request" {
            break;
        }
    }
    assert_eq!(
        seen,
        [
            "Start",
            "Stop",
            "Hold",
            "Resume",
            "Emergency stop",
            "token-request"
        ],
        "the focus order"
    );
    press(&ann, Keyboard::Enter).await;
    wait_text(&ann, "#you", "You hold the token.").await;
    // The focus moved from the vanished request button to its replacement.
    assert_eq!(focused(&ann).await, "token-release");
    press(&ann, Keyboard::Space).await;
    wait_log(&ann, "token released").await;
    wait_text(&ann, "#you", "You do not hold the token.").await;
    assert_eq!(focused(&ann).await, "token-request");
    world.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs chromium and chromium-driver"]
async fn screenshot_the_page_fits_1280x800_and_subscribes_to_the_live_channels() {
    let _one = ONE_AT_A_TIME.lock().await;
    let world = World::new().await;
    let service = world.service();
    // The scene, set over HTTP: ann holds the token, bob waits, ann has booked a slot.
    let ann = service.login("ann").await;
    let bob = service.login("bob").await;
    let (status, _, _) = service
        .http("POST", "/api/token", Some(&ann), json!({}))
        .await;
    assert_eq!(status, 200);
    let (status, _, _) = service
        .http("POST", "/api/token", Some(&bob), json!({}))
        .await;
    assert_eq!(status, 202);
    let start = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_millis() as i64
        + 2 * 3_600_000;
    let (status, _, body) = service
        .http(
            "POST",
            "/api/bookings",
            Some(&ann),
            json!({ "start": start, "end": start + 3_600_000 }),
        )
        .await;
    assert_eq!(status, 201, "{body}");

    let root = world.browser().await;
    let screenshots = std::env::var_os("NCS_WEB_SCREENSHOTS").map(PathBuf::from);
    wait_text(&root, "#login-title", "Log in").await;
    if let Some(dir) = &screenshots {
        std::fs::write(dir.join("web-login.png"), root.screenshot().await.unwrap()).unwrap();
    }
    log_in_as(&root, "root").await;
    wait_text(&root, "#holder", "ann holds the token").await;
    wait_text(&root, "#queue", "bob").await;
    wait_text(&root, "#bookings", "ann").await;
    wait_text(&root, "#audit", "token-granted").await;
    // The service's own /ws: the page connects, takes the advertised channels and subscribes;
    // no node sends telemetry here, so it says that none has come yet.
    wait_text(
        &root,
        "#telemetry",
        "no telemetry yet: subscribed to /loop/tracking, /loop/input",
    )
    .await;
    let log = text(&root, "#log").await;
    assert!(!log.contains("security policy"), "{log}");

    let size = root
        .execute(
            "return [window.innerWidth, window.innerHeight, \
             document.documentElement.scrollWidth]",
            vec![],
        )
        .await
        .unwrap();
    let [width, height, scroll] = [0, 1, 2].map(|i| size[i].as_i64().unwrap());
    assert_eq!((width, height), (1280, 800), "the viewport");
    assert!(
        scroll <= width,
        "a horizontal scroll bar: {scroll} > {width}"
    );
    // The main-state buttons, the token, the controller and the charts are in the first
    // screen, without scrolling.
    for css in [
        "button[data-command='emergency-stop']",
        "#token-preempt",
        "#law-name",
        "#chart-input",
    ] {
        let bottom = root
            .execute(
                "return document.querySelector(arguments[0]).getBoundingClientRect().bottom",
                vec![json!(css)],
            )
            .await
            .unwrap();
        let bottom = bottom.as_f64().unwrap();
        assert!(
            bottom <= 800.0,
            "{css} ends at {bottom} px, below the first screen"
        );
    }
    if let Some(dir) = &screenshots {
        std::fs::write(dir.join("web-page.png"), root.screenshot().await.unwrap()).unwrap();
    }
    world.finish().await;
}

/// The page's Foxglove client and charts, fed in the browser itself: the `advertise` message
/// and binary frames are handed to the page's own handlers (no socket: this service has no
/// `/ws`), which subscribe to the two topics, decode the frames and draw a 10 s window.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs chromium and chromium-driver"]
async fn the_chart_client_subscribes_decodes_foxglove_frames_and_keeps_a_10_s_window() {
    let _one = ONE_AT_A_TIME.lock().await;
    let world = World::new().await;
    let ann = world.browser().await;
    log_in_as(&ann, "ann").await;
    wait_text(&ann, "#telemetry", "no telemetry").await;

    let sent = ann
        .execute(
            r#"
            telemetry.stop();   // no reconnection attempts while frames are fed by hand
            const sent = [];
            const socket = { send: (text) => sent.push(JSON.parse(text)) };
            telemetry.onText(socket, JSON.stringify({ op: 'serverInfo', name: 'x' }));
            telemetry.onText(socket, JSON.stringify({ op: 'advertise', channels: [
                { id: 7, topic: '/loop/tracking', encoding: 'json', schemaName: 't', schema: '' },
                { id: 8, topic: '/loop/tau_sc', encoding: 'json', schemaName: 's', schema: '' },
                { id: 9, topic: '/loop/input', encoding: 'json', schemaName: 'u', schema: '' },
                { id: 10, topic: '/loop/input', encoding: 'json', schemaName: 'u', schema: '' },
            ] }));
            return sent;
            "#,
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(
        sent,
        json!([{ "op": "subscribe", "subscriptions": [
            { "id": 1, "channelId": 7 },
            { "id": 2, "channelId": 9 },
        ] }]),
        "one subscription per wanted topic"
    );

    // 12 s of samples at 50 Hz on both subscriptions, one frame with an unknown
    // subscription id and one with another opcode (both ignored).
    let state = ann
        .execute(
            r#"
            function frame(opcode, subscription, tNs, payload) {
                const body = new TextEncoder().encode(JSON.stringify(payload));
                const buffer = new ArrayBuffer(13 + body.length);
                const view = new DataView(buffer);
                view.setUint8(0, opcode);
                view.setUint32(1, subscription, true);
                view.setBigUint64(5, BigInt(tNs), true);
                new Uint8Array(buffer, 13).set(body);
                return buffer;
            }
            for (let k = 0; k <= 600; k += 1) {
                const t = k * 0.02;
                const ns = Math.round(t * 1e9);
                telemetry.onBinary(frame(1, 1, ns, { t_s: t, y: [Math.sin(t), 0.5 * Math.cos(t)], r: [1, 0.5] }));
                telemetry.onBinary(frame(1, 2, ns, { t_s: t, u: [Math.cos(t)] }));
            }
            telemetry.onBinary(frame(1, 99, 0, { t_s: 100, y: [50], r: [50] }));
            telemetry.onBinary(frame(2, 1, 0, { t_s: 100, y: [50], r: [50] }));
            const y0 = tracking.series.get('y0');
            return {
                first: y0.t[0], last: y0.t[y0.t.length - 1], count: y0.t.length,
                keys: [...tracking.series.keys()], inputs: [...inputs.series.keys()],
                dashed: [...document.querySelectorAll('#legend-tracking .swatch.dashed')]
                    .map((s) => s.parentElement.textContent),
            };
            "#,
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(state["last"], 12.0, "{state}");
    let first = state["first"].as_f64().unwrap();
    assert!((1.0 - 1e-9..=2.0 + 1e-9).contains(&first), "{state}");
    assert_eq!(state["keys"], json!(["y0", "r0", "y1", "r1"]), "{state}");
    assert_eq!(state["inputs"], json!(["u0"]), "{state}");
    assert_eq!(
        state["dashed"],
        json!(["r[0] reference", "r[1] reference"]),
        "{state}"
    );
    wait_text(&ann, "#telemetry", "live: /loop/tracking, /loop/input").await;
    let legend = text(&ann, "#legend-tracking").await;
    for label in [
        "y[0] output",
        "r[0] reference",
        "y[1] output",
        "r[1] reference",
    ] {
        assert!(legend.contains(label), "{legend}");
    }

    // Drawn: the first output's and the second's colours are on the canvas.
    let deadline = Instant::now() + WAIT;
    loop {
        let counts = ann
            .execute(
                r#"
                const canvas = document.getElementById('chart-tracking');
                const data = canvas.getContext('2d').getImageData(0, 0, canvas.width, canvas.height).data;
                const near = (i, r, g, b) => Math.abs(data[i] - r) + Math.abs(data[i + 1] - g) + Math.abs(data[i + 2] - b) < 40;
                let blue = 0, orange = 0;
                for (let i = 0; i < data.length; i += 4) {
                    if (near(i, 0x00, 0x72, 0xb2)) blue += 1;
                    if (near(i, 0xd5, 0x5e, 0x00)) orange += 1;
                }
                return [blue, orange];
                "#,
                vec![],
            )
            .await
            .unwrap();
        let [blue, orange] = [0, 1].map(|i| counts[i].as_u64().unwrap());
        if blue > 100 && orange > 100 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the lines are not drawn: {blue} blue, {orange} orange pixels"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // A new run (time back to 0.5 s) starts the window over.
    let after = ann
        .execute(
            r#"
            function frame(subscription, payload) {
                const body = new TextEncoder().encode(JSON.stringify(payload));
                const buffer = new ArrayBuffer(13 + body.length);
                const view = new DataView(buffer);
                view.setUint8(0, 1);
                view.setUint32(1, subscription, true);
                new Uint8Array(buffer, 13).set(body);
                return buffer;
            }
            telemetry.onBinary(frame(1, { t_s: 0.5, y: [0, 0], r: [1, 1] }));
            telemetry.onBinary(frame(2, { t_s: 0.5, u: [0] }));
            return [tracking.tMax, tracking.points(), inputs.tMax, inputs.points()];
            "#,
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(
        after,
        json!([0.5, 4, 0.5, 1]),
        "the windows after a new run"
    );
    world.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs chromium and chromium-driver"]
async fn the_holder_extends_an_administrator_pre_empts_and_reads_the_audit_log() {
    let _one = ONE_AT_A_TIME.lock().await;
    let world = World::new().await;
    let ann = world.browser().await;
    let root = world.browser().await;
    log_in_as(&ann, "ann").await;
    log_in_as(&root, "root").await;
    // An operator has no audit log and no pre-emption.
    assert!(
        !ann.find(Locator::Css("#audit-section"))
            .await
            .unwrap()
            .is_displayed()
            .await
            .unwrap()
    );

    click(&ann, "#token-request").await;
    wait_text(&ann, "#you", "You hold the token.").await;
    wait_log(&ann, "token-granted: ").await;
    click(&ann, "#token-extend").await;
    wait_log(&ann, "token extended, at most until").await;

    wait_text(&root, "#holder", "ann holds the token").await;
    click(&root, "#token-preempt").await;
    wait_log(&root, "token taken over").await;
    wait_text(&root, "#you", "You hold the token.").await;
    // Ann's page learns it from its status: not the holder, and a notice says why.
    wait_text(&ann, "#you", "You do not hold the token.").await;
    wait_text(&ann, "#holder", "root holds the token").await;
    let line = wait_log(&ann, "token-released: ").await;
    assert!(line.to_lowercase().contains("preempt"), "{line}");

    click(&root, "#audit-refresh").await;
    let audit = wait_text(&root, "#audit", "token-released").await;
    for kind in ["connected", "token-granted", "extended"] {
        assert!(
            audit.contains(kind),
            "{kind} not in the audit log:\n{audit}"
        );
    }
    world.finish().await;
}

/// `ncs sim --serve` at real time: the page shows a virtual-time run whose chart moves, read
/// from the page's own chart state a second apart: the newest plotted time advances by about
/// a second and the plotted outputs change; a command is refused with the mode's reason.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs chromium and chromium-driver"]
async fn a_run_served_by_ncs_sim_moves_the_chart() {
    let _one = ONE_AT_A_TIME.lock().await;
    let world = World::sim(
        "smoke.toml",
        &[
            "--set",
            "run.duration=\"40s\"",
            "--set",
            "controller.reference={ kind = \"sine\", amplitude = 5.0, period = \"3s\" }",
            "--speed",
            "1",
            "--no-plots",
        ],
    )
    .await;
    let ann = world.browser().await;
    log_in_as(&ann, "ann").await;
    wait_text(&ann, "#plant-name", "smoke").await;
    wait_text(&ann, "#law-name", "Law: gpc-ncs").await;
    wait_text(&ann, "#states-hint", "virtual-time run").await;
    wait_text(&ann, "#telemetry", "live: /loop/tracking, /loop/input").await;

    // The newest plotted time and the last second of plotted outputs, from the page's charts.
    let read = || async {
        ann.execute(
            r#"
            const y0 = tracking.series.get('y0');
            const t = y0.t[y0.t.length - 1];
            const recent = (s) => s.v.filter((_, i) => s.t[i] > t - 1);
            return { t, tMax: tracking.tMax, y0: recent(y0),
                     y1: recent(tracking.series.get('y1')), u: inputs.points() };
            "#,
            vec![],
        )
        .await
        .unwrap()
    };
    // About a second of virtual time per second of wall time between the two readings: a
    // stall of the machine (or of the browser) can spoil one pair, so up to five are taken.
    let mut pairs = Vec::new();
    for _ in 0..5 {
        let first = read().await;
        let started = Instant::now();
        tokio::time::sleep(Duration::from_secs(1)).await;
        let second = read().await;
        let wall = started.elapsed().as_secs_f64();
        let advanced = second["t"].as_f64().unwrap() - first["t"].as_f64().unwrap();
        let paced = (0.5..=2.0).contains(&(advanced / wall));
        let moved = first["y0"] != second["y0"] && first["y1"] != second["y1"];
        let drawn = first["y0"].as_array().unwrap().len() > 10
            && second["t"] == second["tMax"]
            && second["u"].as_u64().unwrap() > 10;
        if paced && moved && drawn {
            pairs.clear();
            break;
        }
        pairs.push(format!(
            "{advanced:.3} s in {wall:.3} s: {first} then {second}"
        ));
    }
    assert!(
        pairs.is_empty(),
        "the chart did not move at the run's pace:\n{}",
        pairs.join("\n")
    );

    // The run follows its file: a command is refused, and the page says why.
    click(&ann, "button[data-command='hold']").await;
    let line = wait_log(&ann, "hold refused (409)").await;
    assert!(line.contains("virtual-time run"), "{line}");
    world.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs chromium and chromedriver (run by .ci/run)"]
async fn a_square_wave_served_by_ncs_sim_fills_the_attributes_and_the_live_state() {
    let _one = ONE_AT_A_TIME.lock().await;
    // Steps of ±5 every second: each is measured when the next begins.
    let world = World::sim(
        "smoke.toml",
        &[
            "--set",
            "run.duration=\"40s\"",
            "--set",
            "controller.reference={ kind = \"square\", amplitude = 5.0, period = \"2s\" }",
            "--speed",
            "1",
            "--no-plots",
        ],
    )
    .await;
    let ann = world.browser().await;
    log_in_as(&ann, "ann").await;
    wait_text(&ann, "#live-state-status", "(live)").await;
    // The active law from its telemetry, each parameter with the range from the status.
    wait_text(&ann, "#live-law", "Law: gpc-ncs").await;
    let parameters = wait_text(&ann, "#live-parameters", "[").await;
    assert!(!parameters.contains("unknown"), "{parameters}");
    // The actuator's own telemetry.
    let actuator = wait_text(&ann, "#actuator-state", "State running").await;
    assert!(actuator.contains("buffer"), "{actuator}");
    let health = wait_text(&ann, "#node-health", "actuator: lateness p99").await;
    assert!(health.contains("controller: lateness p99"), "{health}");
    // The attributes panel fills: both outputs, each with finite times and its step's tick.
    let deadline = Instant::now() + WAIT;
    let attributes = loop {
        let shown = ann
            .execute("return liveState.attributes;", vec![])
            .await
            .unwrap();
        // A step after the first (which begins at the first measurement, not on the grid).
        let later = |a: &Value| a["step_k"].as_u64().is_some_and(|k| k >= 100);
        if shown
            .as_array()
            .is_some_and(|a| a.len() == 2 && a.iter().all(later))
        {
            break shown;
        }
        assert!(
            Instant::now() < deadline,
            "no attributes of both outputs after {WAIT:?}: {shown}; the table: {}",
            text(&ann, "#attributes").await
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    for a in attributes.as_array().unwrap() {
        let rise = a["rise_time_s"].as_f64().unwrap();
        let settling = a["settling_time_s"].as_f64().unwrap();
        assert!(rise > 0.0 && rise <= 1.0, "{a}");
        assert!((0.0..=1.0).contains(&settling), "{a}");
        assert_eq!(a["target"].as_f64().unwrap().abs(), 5.0, "{a}");
        // Steps begin every 100 ticks of 10 ms.
        assert_eq!(a["step_k"].as_u64().unwrap() % 100, 0, "{a}");
    }
    let table = text(&ann, "#attributes").await;
    assert!(table.contains("y[0]") && table.contains("y[1]"), "{table}");
    assert!(
        ann.execute(
            "return document.getElementById('attributes-empty').hidden;",
            vec![]
        )
        .await
        .unwrap()
        .as_bool()
        .unwrap()
    );
    // Still nothing scrolls sideways at 1280x800.
    let overflow = ann
        .execute(
            "return document.documentElement.scrollWidth - document.documentElement.clientWidth;",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(
        overflow.as_i64(),
        Some(0),
        "horizontal overflow: {overflow}"
    );
    world.finish().await;
}
