//! `ncs-web`: the web tier's service and its user administration.
//!
//! ```text
//! ncs-web user add NAME --level 0|1|2 --password-file FILE [--db PATH]
//! ncs-web user list [--db PATH]
//! ncs-web serve [--db PATH] [--listen ADDR] [--tls-cert PEM --tls-key PEM]
//!               [--experiment FILE --to ROLE=ADDR ... --telemetry ADDR]
//!               [--virtual-time] [--until-stdin-closes]
//! ```
//!
//! Without `--db` the store is `NCS_WEB_DB`, else `<run root>/web.sqlite`
//! (`ncs_shell::run_root`). `serve` prints its URL (`http://` or, with TLS, `https://`) on
//! standard output, after a `telemetry ADDR` line when it receives telemetry (the address
//! bound, so that `--telemetry 127.0.0.1:0` can be announced).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use ncs_experiment::{Experiment, NodeAddress, Role, Target};
use ncs_web::plant::{CommandClient, CommandLink, LawInfo};
use ncs_web::service::{App, PlantAccess, ServiceConfig, SystemClock, serve};
use ncs_web::store::Store;
use ncs_web::telemetry::ReceiverConfig;
use ncs_web::tls::TlsListener;
use ncs_web_core::{Level, Time};

#[derive(Parser, Debug)]
#[command(
    name = "ncs-web",
    about = "The web tier: users, the control token, bookings and commands over HTTP"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// Parsed once at start: the size of the serve variant costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand, Debug)]
enum Command {
    /// Manage users.
    User {
        #[command(subcommand)]
        action: UserAction,
    },
    /// Run the HTTP service.
    Serve(ServeArgs),
}

#[derive(Subcommand, Debug)]
enum UserAction {
    /// Add a user; the password is read from a file (its one trailing newline dropped).
    Add {
        /// The user name: 1 to 64 letters, digits, '.', '_' or '-'.
        name: String,
        /// 0 guest (watch), 1 operator (token, commands, bookings), 2 administrator.
        #[arg(long)]
        level: Level,
        /// A file holding the password (at least 8 characters).
        #[arg(long)]
        password_file: PathBuf,
        /// The SQLite store, created if missing (default: NCS_WEB_DB, else
        /// <run root>/web.sqlite, the run root being NCS_RUN_ROOT or runs/).
        #[arg(long)]
        db: Option<PathBuf>,
    },
    /// List the users and their levels.
    List {
        /// The SQLite store (default: NCS_WEB_DB, else <run root>/web.sqlite).
        #[arg(long)]
        db: Option<PathBuf>,
    },
}

#[derive(clap::Args, Debug)]
struct ServeArgs {
    /// The SQLite store, created if missing (default: NCS_WEB_DB, else <run root>/web.sqlite,
    /// the run root being NCS_RUN_ROOT or runs/).
    #[arg(long)]
    db: Option<PathBuf>,
    /// Where to listen for HTTP (HTTPS with --tls-cert).
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: SocketAddr,
    /// Serve HTTPS (and wss:// for /ws) with this PEM certificate chain, leaf first; the
    /// session cookie is then Secure.
    #[arg(long, value_name = "PEM", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// The PEM private key of --tls-cert.
    #[arg(long, value_name = "PEM", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// The experiment file: run id, key and period for run control, the controller's law
    /// for parameter ranges, the plant's name.
    #[arg(long)]
    experiment: Option<PathBuf>,
    /// A node to send run control to, as ROLE=ADDR (repeat; needs --experiment).
    #[arg(long = "to", value_name = "ROLE=ADDR", requires = "experiment")]
    to: Vec<NodeAddress>,
    /// Keep-alive interval, e.g. `60s`.
    #[arg(long, default_value = "60s")]
    keep_alive: String,
    /// Grace after a missed keep-alive, e.g. `15s`.
    #[arg(long, default_value = "15s")]
    grace: String,
    /// Longest hold of the token without an extension, e.g. `30min`.
    #[arg(long, default_value = "30min")]
    max_hold: String,
    /// Most sessions at once.
    #[arg(long, default_value_t = 32)]
    quota: usize,
    /// Mark the session cookie Secure (behind a TLS proxy; implied by --tls-cert).
    #[arg(long)]
    secure_cookie: bool,
    /// Receive the nodes' live telemetry on this UDP address (default: the experiment's
    /// `[nodes] telemetry`; needs --experiment for the run id and key).
    #[arg(long, value_name = "ADDR", requires = "experiment")]
    telemetry: Option<SocketAddr>,
    /// Another origin that may open /ws besides the service's own (repeat).
    #[arg(long = "allow-origin", value_name = "ORIGIN")]
    allow_origin: Vec<String>,
    /// The telemetry comes from a virtual-time run (`ncs sim --serve`), not from nodes:
    /// commands are refused with 409 and the page says why.
    #[arg(long, conflicts_with = "to")]
    virtual_time: bool,
    /// Also stop when standard input reaches its end (how `ncs sim --serve` stops the service
    /// it started, and how the service ends when that process ends, however it ends).
    #[arg(long)]
    until_stdin_closes: bool,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::User { action } => user(action),
        Command::Serve(args) => run_service(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("ncs-web: {error:#}");
            ExitCode::FAILURE
        }
    }
}

fn now() -> Time {
    use ncs_web::service::Clock as _;
    SystemClock.now()
}

fn read_password(path: &Path) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--password-file {}", path.display()))?;
    let password = text
        .strip_suffix("\r\n")
        .or_else(|| text.strip_suffix('\n'))
        .unwrap_or(&text);
    Ok(password.to_string())
}

fn user(action: UserAction) -> anyhow::Result<()> {
    match action {
        UserAction::Add {
            name,
            level,
            password_file,
            db,
        } => {
            let password = read_password(&password_file)?;
            let store = open_store(db, true)?;
            store.add_user(&name, level, &password, now())?;
            store.audit(
                now(),
                &name,
                "user-added",
                &format!("level {}", level.number()),
            )?;
            ncs_shell::outln!("added {name} at {level}");
        }
        UserAction::List { db } => {
            let store = open_store(db, false)?;
            for user in store.users()? {
                ncs_shell::outln!("{}\t{}", user.name, user.level.number());
            }
        }
    }
    Ok(())
}

/// The store at `db`, or at the default place (`NCS_WEB_DB`, else `<run root>/web.sqlite`);
/// with `create`, the default place's directory is made when missing.
fn open_store(db: Option<PathBuf>, create: bool) -> anyhow::Result<Store> {
    let (path, given) = match db {
        Some(path) => (path, true),
        None => (ncs_shell::run_root::default_web_store(), false),
    };
    let shown = if given {
        format!("--db {}", path.display())
    } else {
        format!(
            "the default store {} (NCS_WEB_DB, else <run root>/web.sqlite; --db PATH for \
             another)",
            path.display()
        )
    };
    if !given && !path.exists() {
        match path.parent() {
            Some(dir) if create && !dir.as_os_str().is_empty() => std::fs::create_dir_all(dir)
                .with_context(|| format!("{shown}: creating {}", dir.display()))?,
            _ if !create => anyhow::bail!(
                "{shown}: no such file (make it with: ncs-web user add NAME --level 2 \
                 --password-file FILE)"
            ),
            _ => {}
        }
    }
    Store::open(&path).with_context(|| shown)
}

fn millis(flag: &str, text: &str) -> anyhow::Result<i64> {
    let delta = ncs_experiment::units::parse_duration(text)
        .map_err(|e| anyhow::anyhow!("{flag} {text:?}: {e}"))?;
    Ok(delta.as_nanos() / 1_000_000)
}

/// The telemetry receiver of `exp`'s run ([`ReceiverConfig::of_experiment`]).
fn telemetry_config(exp: &Experiment, path: &Path) -> anyhow::Result<ReceiverConfig> {
    let key = exp.load_key(path).map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(ReceiverConfig::of_experiment(exp, key))
}

fn run_service(args: ServeArgs) -> anyhow::Result<()> {
    let tls = match (&args.tls_cert, &args.tls_key) {
        (Some(cert), Some(key)) => Some(ncs_web::tls::server_config(cert, key)?),
        _ => None,
    };
    let mut config = ServiceConfig {
        secure_cookie: args.secure_cookie || tls.is_some(),
        allowed_origins: args.allow_origin.clone(),
        virtual_time: args.virtual_time,
        ..ServiceConfig::default()
    };
    config.supervisor.keep_alive_ms = millis("--keep-alive", &args.keep_alive)?;
    config.supervisor.grace_ms = millis("--grace", &args.grace)?;
    config.supervisor.max_hold_ms = millis("--max-hold", &args.max_hold)?;
    config.supervisor.client_quota = args.quota;
    let mut plant = PlantAccess::default();
    let mut telemetry = None;
    if let Some(path) = &args.experiment {
        let exp = Experiment::load(path).map_err(|e| anyhow::anyhow!("{e}"))?;
        config.plant = exp.run.name.clone();
        plant.law = Some(
            LawInfo::from_experiment(&exp)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?,
        );
        if !args.to.is_empty() {
            let key = exp.load_key(path).map_err(|e| anyhow::anyhow!("{e}"))?;
            let targets: Vec<Target> = args.to.iter().map(|&to| exp.nodes.target(to)).collect();
            let controller = args.to.iter().find(|to| to.role == Role::Controller);
            if let Some(to) = controller {
                let client = CommandClient::new(&exp, key.as_ref(), to.address)
                    .context("binding the supervisory-command socket")?;
                plant.commands = Some(client);
            }
            let link = CommandLink::new(exp.run.effective_run_id(), key, exp.run.period, targets)
                .context("binding the supervisor's UDP socket")?
                .with_names(args.to.iter().map(|to| to.role.to_string()));
            plant.link = Some(link);
        }
        let listen = match (args.telemetry, &exp.nodes.telemetry) {
            (Some(addr), _) => Some(addr),
            (None, Some(text)) => Some(text.parse::<SocketAddr>().map_err(|e| {
                anyhow::anyhow!(
                    "{}: [nodes] telemetry = {text:?}: expected IP:PORT ({e})",
                    path.display()
                )
            })?),
            (None, None) => None,
        };
        if let Some(listen) = listen {
            telemetry = Some((listen, telemetry_config(&exp, path)?));
        }
    }
    let store = open_store(args.db.clone(), true)?;
    let app = App::new(store, config, Arc::new(SystemClock), plant)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the runtime")?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(args.listen)
            .await
            .with_context(|| format!("--listen {}", args.listen))?;
        let local = listener.local_addr()?;
        if let Some((addr, receiver)) = telemetry {
            let socket = ncs_web::telemetry::bind(addr)
                .await
                .with_context(|| format!("--telemetry {addr}"))?;
            let bound = socket.local_addr()?;
            tracing::info!(telemetry = %bound, "Receiving telemetry");
            ncs_shell::outln!("telemetry {bound}");
            tokio::spawn(ncs_web::telemetry::receive(
                socket,
                receiver,
                Arc::clone(app.hub()),
                || {
                    ncs_protocol::time::RefTime::from_nanos(
                        ncs_runtime::clock::now_local().as_nanos(),
                    )
                },
            ));
        }
        let scheme = if tls.is_some() { "https" } else { "http" };
        tracing::info!(%local, scheme, "Serving");
        ncs_shell::outln!("{scheme}://{local}/");
        let stdin_closed = if args.until_stdin_closes {
            Some(stdin_closed()?)
        } else {
            None
        };
        let shutdown = shutdown(stdin_closed)?;
        match tls {
            Some(tls) => {
                let listener = TlsListener::new(listener, tls).context("starting TLS")?;
                serve(listener, app, shutdown).await.context("serving")
            }
            None => serve(listener, app, shutdown).await.context("serving"),
        }
    })
}

/// Resolves on Ctrl-C (SIGINT), SIGTERM, or when `stdin_closed` fires.
fn shutdown(
    stdin_closed: Option<tokio::sync::oneshot::Receiver<()>>,
) -> anyhow::Result<impl std::future::Future<Output = ()> + Send + 'static> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut terminate =
        signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    Ok(async move {
        let stdin = async {
            match stdin_closed {
                Some(closed) => {
                    let _ = closed.await;
                }
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => tracing::info!("Interrupted"),
            _ = terminate.recv() => tracing::info!("Terminated"),
            () = stdin => tracing::info!("Standard input closed"),
        }
    })
}

/// Fires when standard input reaches its end (or cannot be read): a thread of its own reads
/// and discards it.
fn stdin_closed() -> anyhow::Result<tokio::sync::oneshot::Receiver<()>> {
    use std::io::Read as _;
    let (closed, receiver) = tokio::sync::oneshot::channel();
    std::thread::Builder::new()
        .name("stdin-watch".into())
        .spawn(move || {
            let mut stdin = std::io::stdin().lock();
            let mut buf = [0u8; 256];
            while matches!(stdin.read(&mut buf), Ok(n) if n > 0) {}
            let _ = closed.send(());
        })
        .context("starting the standard-input watch")?;
    Ok(receiver)
}
