//! The experiment file: one TOML file that describes a whole run, read by every daemon and by
//! the virtual-time testbed.
//!
//! The schema style holds for every section, now and later:
//! - every struct is `#[serde(rename_all = "kebab-case", deny_unknown_fields)]`, so a typo is an
//!   error, not a silently ignored key;
//! - every key has a named default function, so the defaults are documented in one place;
//! - values with units carry them (`"10ms"`, `"100Hz"`, `"5%"`, see [`units`]); no key has its
//!   unit in its name, and such a key (`watchdog-ms`) is refused naming the one that replaces it;
//! - every section derives `schemars::JsonSchema`, so [`schema`] gives the JSON Schema and the
//!   key reference from the same types;
//! - parse errors are fatal and name the file, the key (as a dotted path) and what was
//!   expected; semantic problems are collected by [`Experiment::check`] so that all of them are
//!   reported at once; binaries exit with [`EXIT_CONFIG`] (78) before starting anything.
//!
//! Sections so far: `[run]`, `[nodes]`, `[clock]`, `[plant]`, `[sensor]`, `[controller]`,
//! `[actuator]`, `[network]`, `[realtime]`: the whole run; `[hinf]` describes an H-infinity design problem
//! and `[stability]` a stability-bound computation. Component sections are the components' own config
//! types, so the schema and the cores agree by construction.
//!
//! ```
//! let exp = ncs_experiment::Experiment::from_toml_str(
//!     "[run]\nperiod = \"10ms\"\nduration = \"2s\"\n",
//!     "inline.toml",
//! )
//! .unwrap();
//! assert_eq!(exp.run.steps(), 200);
//! ```
#![forbid(unsafe_code)]

pub mod clock;
pub mod error;
pub mod network;
pub mod nodes;
pub mod overrides;
pub mod realtime;
pub mod run;
pub mod schema;
mod sections;
pub mod supervisor;
pub mod units;

use std::path::{Path, PathBuf};

use ncs_protocol::CodecConfig;
use serde::{Deserialize, Serialize};

pub use clock::{ClockSection, ResyncPolicy, SimulatedClock};
pub use error::{ConfigError, EXIT_CONFIG, Problem};
pub use network::{Effective, NetworkSection, PathConfig, RelayBounds};
pub use nodes::{NodeAddress, NodeConfig, NodesSection, Role, SupervisorNodeConfig, Target};
pub use overrides::{Override, OverrideError};
pub use realtime::RealtimeSection;
pub use run::RunSection;
pub use supervisor::SupervisorSection;

/// A whole experiment file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Experiment {
    /// `[run]`.
    #[serde(default)]
    pub run: RunSection,
    /// `[nodes]`.
    #[serde(default)]
    pub nodes: NodesSection,
    /// `[clock]`.
    #[serde(default)]
    pub clock: ClockSection,
    /// `[plant]`: the simulated plant behind the virtual DAQ (plant-sim). Default: the thesis's
    /// identified manipulator model.
    #[serde(default = "sections::default_plant")]
    pub plant: plant_sim::PlantConfig,
    /// `[sensor]`: sampling, filtering and the velocity estimate (sensor-node).
    #[serde(default)]
    pub sensor: sensor_node::SensorConfig,
    /// `[controller]`: the strategy and its parameters (controller-node).
    #[serde(default)]
    pub controller: controller_node::ControllerConfig,
    /// `[actuator]`: the plan buffer, fallbacks, watchdog and input limits (actuator-node).
    #[serde(default)]
    pub actuator: actuator_node::ActuatorConfig,
    /// `[network]`: the impairments of each direction (netem-relay).
    #[serde(default)]
    pub network: NetworkSection,
    /// `[supervisor]`: the supervisor node (`[controller.servo] supervision = "remote"`).
    #[serde(default)]
    pub supervisor: SupervisorSection,
    /// `[hinf]`: the robust H-infinity design problem (`ncs design hinf FILE`); optional.
    #[serde(default)]
    pub hinf: Option<ncs_control::hinf::HinfDesignConfig>,
    /// `[stability]`: the grid of the thesis's stability computation (`ncs analyze
    /// stability FILE`, Theorem 4.3) for the file's `[controller.mpc]`; optional.
    #[serde(default)]
    pub stability: Option<ncs_design::stability::StabilityConfig>,
    /// `[estimation-bound]`: the horizons and terminal fractions of Chapter 5's bound on the
    /// tolerable state-estimation error (`ncs analyze estimation-bound FILE`, thesis Table 5.1)
    /// for the file's `[controller.mpc]`; optional (the thesis's §5.5 study when absent).
    #[serde(default)]
    pub estimation_bound: Option<ncs_design::estimation_bound::EstimationBoundConfig>,
    /// `[realtime]`: scheduling requests of the daemons' tick threads (ignored in virtual time).
    #[serde(default)]
    pub realtime: RealtimeSection,
}

/// `file` as named in the experiment file at `experiment_path`: a relative path is taken from
/// that file's directory, as every node and tool resolves it.
fn beside(experiment_path: &Path, file: &Path) -> PathBuf {
    if file.is_absolute() {
        file.to_owned()
    } else {
        experiment_path
            .parent()
            .unwrap_or(Path::new("."))
            .join(file)
    }
}

impl Experiment {
    /// Read, parse and check an experiment file.
    /// A file without a single key is refused: it would run every default, which is
    /// seldom what was meant (an empty [`Self::from_toml_str`] text gives the defaults).
    pub fn load(path: impl AsRef<Path>) -> Result<Experiment, ConfigError> {
        let path = path.as_ref();
        let text = read_file(path)?;
        Self::from_toml_str(&text, path)
    }

    /// Read an experiment file, apply `--set KEY=VALUE` overrides, then parse and check it.
    /// Errors name the file; an overridden key that does not exist is an unknown key.
    pub fn load_with_overrides(
        path: impl AsRef<Path>,
        overrides: &[Override],
    ) -> Result<Experiment, ConfigError> {
        let path = path.as_ref();
        if overrides.is_empty() {
            return Self::load(path);
        }
        let text = read_file(path)?;
        let mut doc: toml::Table = match toml::from_str(&text) {
            Ok(doc) => doc,
            // Let the ordinary parser report the syntax error with its position.
            Err(_) => return Self::from_toml_str(&text, path),
        };
        for o in overrides {
            o.apply(&mut doc).map_err(|e| ConfigError::Parse {
                file: path.to_owned(),
                key: Some(o.key.join(".")),
                message: e.to_string(),
                line: None,
                column: None,
            })?;
        }
        let text = toml::to_string(&doc).map_err(|e| ConfigError::Parse {
            file: path.to_owned(),
            key: None,
            message: format!("cannot apply the overrides: {e}"),
            line: None,
            column: None,
        })?;
        // Positions would point into the rewritten text, so they are dropped.
        Self::from_toml_str(&text, path).map_err(ConfigError::without_positions)
    }

    /// Parse and check an experiment from text; `file` is used in error messages.
    pub fn from_toml_str(text: &str, file: impl AsRef<Path>) -> Result<Experiment, ConfigError> {
        let file = file.as_ref().to_owned();
        let mut experiment = parse(text, &file)?;
        if let Ok(doc) = text.parse::<toml::Table>() {
            sections::follow_plant(&mut experiment, &doc);
        }
        experiment.resolve_key_file(&file);
        let mut problems = Vec::new();
        experiment
            .network
            .uplink
            .apply_per_direction("uplink", &mut problems);
        experiment
            .network
            .downlink
            .apply_per_direction("downlink", &mut problems);
        experiment
            .network
            .supervisor
            .apply_per_direction("supervisor", &mut problems);
        problems.extend(experiment.resolve_hinf_gains(&file));
        problems.extend(experiment.resolve_explicit_tree(&file));
        problems.extend(experiment.check());
        if problems.is_empty() {
            Ok(experiment)
        } else {
            Err(ConfigError::Invalid { file, problems })
        }
    }

    /// The plant's number of outputs and inputs; `None` when the plant cannot be built (a
    /// problem [`Self::check`] reports).
    pub fn plant_shape(&self) -> Option<(usize, usize)> {
        plant_sim::SimulatedPlant::new(&self.plant, self.run.seed)
            .ok()
            .map(|p| (p.model().n_outputs(), p.model().n_inputs()))
    }

    /// The codec configuration of `role`'s loop endpoint: its node id, the run id, the key when
    /// there is one, and its routes ([`NodesSection::routes`]).
    ///
    /// With `[controller.servo] supervision = "remote"` the controller also sends its servo's
    /// state to the supervisor node and takes commands from it
    /// ([`NodesSection::supervision_routes`]); otherwise it refuses everything from that id.
    pub fn codec_config(&self, role: Role, key: Option<&ncs_protocol::Key>) -> CodecConfig {
        let config = CodecConfig::new(self.nodes.node(role).id, self.run.effective_run_id());
        let config = match key {
            Some(key) => config.with_key(key.clone()),
            None => config,
        };
        let config = self.nodes.routes(role, config, self.actuator.report_to);
        if role == Role::Controller && self.remote_supervision() {
            NodesSection::controller_supervision_routes(config)
        } else {
            config
        }
    }

    /// Whether the run has a supervisor node: the strategy `servo` with `[controller.servo]
    /// supervision = "remote"`.
    pub fn remote_supervision(&self) -> bool {
        self.controller.strategy == controller_node::StrategyKind::Servo
            && self.controller.servo.supervision == ncs_supervisor::law::SupervisionSite::Remote
    }

    /// The codec of the supervisor node (node id [`ncs_protocol::node_id::SUPERVISION`]): the
    /// run id, `key` and its routes ([`NodesSection::supervision_routes`]).
    pub fn supervision_codec_config(&self, key: Option<&ncs_protocol::Key>) -> CodecConfig {
        let config = CodecConfig::new(
            ncs_protocol::node_id::SUPERVISION,
            self.run.effective_run_id(),
        );
        let config = match key {
            Some(key) => config.with_key(key.clone()),
            None => config,
        };
        self.nodes.supervision_routes(config)
    }

    /// The codec of the run's supervisor (node id
    /// [`ncs_protocol::node_id::SUPERVISOR`], the web service): the run id, `key` and the
    /// supervisor's routes ([`nodes::NodesSection::supervisor_routes`]).
    pub fn supervisor_codec_config(&self, key: Option<&ncs_protocol::Key>) -> CodecConfig {
        let config = CodecConfig::new(
            ncs_protocol::node_id::SUPERVISOR,
            self.run.effective_run_id(),
        );
        let config = match key {
            Some(key) => config.with_key(key.clone()),
            None => config,
        };
        self.nodes.supervisor_routes(config)
    }

    /// The pre-shared key of `[nodes] key-file`, a relative path taken from the experiment
    /// file's directory (`experiment_path`), as every node and tool resolves it; `None` when
    /// the file names no key. The error says which file and why (unreadable, readable by
    /// others, malformed).
    pub fn load_key(&self, experiment_path: &Path) -> Result<Option<ncs_protocol::Key>, String> {
        let Some(file) = &self.nodes.key_file else {
            return Ok(None);
        };
        let path = beside(experiment_path, file);
        ncs_runtime::key_file::load(&path)
            .map(Some)
            .map_err(|e| format!("nodes.key-file {}: {e}", path.display()))
    }

    /// Makes `[nodes] key-file` absolute (it names a file beside the experiment file), so
    /// that a resolved config written elsewhere, a run directory's or one copied to another
    /// host, still names the same key. The key itself is read only by [`Self::load_key`]: a
    /// resolved config never holds the secret.
    fn resolve_key_file(&mut self, experiment_path: &Path) {
        if let Some(file) = &self.nodes.key_file {
            let path = beside(experiment_path, file);
            self.nodes.key_file = Some(std::path::absolute(&path).unwrap_or(path));
        }
    }

    /// Reads `[controller.mpc] explicit-tree = "FILE"` (relative to the experiment file's
    /// directory, made absolute so that a run directory's resolved config still finds it).
    fn resolve_explicit_tree(&mut self, experiment_path: &Path) -> Vec<Problem> {
        let mpc = &mut self.controller.mpc;
        let Some(file) = &mpc.explicit_tree else {
            return Vec::new();
        };
        let path = beside(experiment_path, file);
        let path = std::path::absolute(&path).unwrap_or(path);
        let tree = std::fs::read_to_string(&path)
            .map_err(|e| e.to_string())
            .and_then(|text| {
                ncs_control::mpc::explicit::ExplicitMpc::from_text(&text).map_err(|e| e.to_string())
            });
        match tree {
            Ok(tree) => {
                mpc.explicit = Some(std::sync::Arc::new(tree));
                mpc.explicit_tree = Some(path);
                Vec::new()
            }
            Err(reason) => vec![Problem::new(
                "controller.mpc.explicit-tree",
                "a readable tree file as `ncs analyze explicit FILE --out TREE` writes it",
                format!("{}: {reason}", path.display()),
            )],
        }
    }

    /// Reads `[controller.hinf] gains = "FILE"` (relative to the experiment file's directory)
    /// and puts the gains inline, so the resolved config of a run directory stands alone;
    /// records the configured network's worst case for the certificate check.
    fn resolve_hinf_gains(&mut self, experiment_path: &Path) -> Vec<Problem> {
        let hinf = &mut self.controller.hinf;
        hinf.network = Some(self.network.worst_case());
        let Some(controller_node::config::HinfGainsSource::File(file)) = &hinf.gains else {
            return Vec::new();
        };
        let path = beside(experiment_path, file);
        let gains = std::fs::read_to_string(&path)
            .map_err(|e| e.to_string())
            .and_then(|text| {
                toml::from_str::<ncs_control::hinf::HinfGains>(&text).map_err(|e| e.to_string())
            });
        match gains {
            Ok(gains) => {
                hinf.gains = Some(controller_node::config::HinfGainsSource::Inline(gains));
                hinf.gains_file = Some(path);
                Vec::new()
            }
            Err(reason) => vec![Problem::new(
                "controller.hinf.gains",
                "a readable gains file as `ncs design hinf` writes it",
                format!("{}: {}", path.display(), reason.trim_end()),
            )],
        }
    }

    /// Every semantic problem of the file, in section order.
    pub fn check(&self) -> Vec<Problem> {
        let mut problems = Vec::new();
        self.run.check(&mut problems);
        self.nodes.check(&mut problems);
        self.clock.check(&mut problems);
        sections::check_plant(self, &mut problems);
        sections::check_sensor(self, &mut problems);
        sections::check_controller(self, &mut problems);
        sections::check_actuator(self, &mut problems);
        self.network.check(&mut problems);
        self.supervisor.check(&mut problems);
        self.realtime.check(self.run.period, &mut problems);
        problems
    }

    /// The resolved experiment, every default filled in, as TOML (written into each run
    /// directory so a run can be repeated exactly). It stands alone: the hinf gains are
    /// inline, and the key file and the explicit tree are named by absolute paths.
    pub fn to_resolved_toml(&self) -> Result<String, toml::ser::Error> {
        toml::to_string_pretty(self)
    }

    /// The resolved experiment with only what this run reads: the sections of the strategies
    /// it does not run (neither `controller.strategy` nor a `[[controller.switch]]` law) and
    /// the design and analysis tools' sections are left out. Also returns the dotted names of
    /// the tables left out. The plant's section is its chosen model's already.
    pub fn to_used_toml(&self) -> Result<(String, Vec<String>), toml::ser::Error> {
        use controller_node::StrategyKind;
        let mut doc = toml::Table::try_from(self)
            .map_err(|e| <toml::ser::Error as serde::ser::Error>::custom(e.to_string()))?;
        let kinds: Vec<StrategyKind> = std::iter::once(self.controller.strategy)
            .chain(self.controller.switch.iter().map(|s| s.strategy))
            .collect();
        let reads = |section: &str| {
            kinds.iter().any(|kind| match kind {
                StrategyKind::GpcNcs | StrategyKind::GpcLocal => section == "gpc",
                StrategyKind::Pid => section == "pid",
                // With output feedback mpc takes the CARIMA model of controller.gpc.
                StrategyKind::Mpc => {
                    section == "mpc"
                        || (section == "gpc"
                            && self.controller.mpc.feedback
                                == ncs_control::mpc::MpcFeedback::Output)
                }
                StrategyKind::Hinf => section == "hinf",
                StrategyKind::Servo => section == "servo",
            })
        };
        let mut left_out = Vec::new();
        if let Some(toml::Value::Table(controller)) = doc.get_mut("controller") {
            for section in ["gpc", "pid", "mpc", "hinf", "servo"] {
                if !reads(section) && controller.remove(section).is_some() {
                    left_out.push(format!("controller.{section}"));
                }
            }
            if self.controller.switch.is_empty() && controller.remove("switch-rate-limit").is_some()
            {
                left_out.push("controller.switch-rate-limit".to_owned());
            }
        }
        for tool in ["hinf", "stability", "estimation-bound"] {
            if doc.remove(tool).is_some() {
                left_out.push(tool.to_owned());
            }
        }
        toml::to_string_pretty(&doc).map(|text| (text, left_out))
    }
}

/// The text of an experiment file; an empty one (nothing but comments and blank lines) is
/// refused.
fn read_file(path: &Path) -> Result<String, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        file: path.to_owned(),
        source,
    })?;
    if text.parse::<toml::Table>().is_ok_and(|t| t.is_empty()) {
        return Err(ConfigError::Parse {
            file: path.to_owned(),
            key: None,
            message: "the file sets no key; an experiment needs at least its [run] (and usually \
                      [plant] and [controller]): start from a copy of configs/default.toml"
                .to_owned(),
            line: None,
            column: None,
        });
    }
    Ok(text)
}

fn parse(text: &str, file: &Path) -> Result<Experiment, ConfigError> {
    let located = |message: String, key: Option<String>, span: Option<std::ops::Range<usize>>| {
        let (line, column) = match span {
            Some(span) => {
                let (l, c) = line_column(text, span.start);
                (Some(l), Some(c))
            }
            None => (None, None),
        };
        ConfigError::Parse {
            file: PathBuf::from(file),
            key,
            message,
            line,
            column,
        }
    };
    let deserializer = toml::Deserializer::parse(text)
        .map_err(|e| located(e.message().to_owned(), None, e.span()))?;
    let first = match serde_path_to_error::deserialize(deserializer) {
        Ok(experiment) => return Ok(experiment),
        Err(e) => e,
    };
    // Read on past the first bad value: drop the key it was found at and read the rest again,
    // until the file reads or a problem cannot be dropped, so that every unknown key and every
    // value of the wrong type is listed at once.
    let first = ParseProblem::new(first);
    let mut doc: toml::Table = match toml::from_str(text) {
        Ok(doc) => doc,
        Err(_) => {
            let key = first.key();
            return Err(located(first.message, key, first.span));
        }
    };
    let spans = toml::de::DeTable::parse(text).ok();
    let mut first = first;
    first.explain_renamed(&doc);
    // The deserializer locates an error inside a buffered table at the table; the path knows
    // the key.
    if let Some(span) = spans
        .as_ref()
        .and_then(|doc| span_of(doc.get_ref(), &first.path))
    {
        first.span = Some(span);
    }
    let mut problems = vec![first];
    while problems.len() < 100 {
        let Some(last) = problems.last() else { break };
        if !remove_path(&mut doc, &last.path) {
            break;
        }
        match serde_path_to_error::deserialize::<_, Experiment>(toml::Value::Table(doc.clone())) {
            Ok(_) => break,
            Err(e) => {
                let mut problem = ParseProblem::new(e);
                if problems.iter().any(|p| p.path == problem.path) {
                    break;
                }
                problem.explain_renamed(&doc);
                // A table whose bad key was dropped may now miss it: a consequence, not news.
                problem.consequence = problems.iter().any(|p| {
                    p.path.len() > problem.path.len() && p.path.starts_with(&problem.path)
                });
                problem.span = spans
                    .as_ref()
                    .and_then(|doc| span_of(doc.get_ref(), &problem.path));
                problems.push(problem);
            }
        }
    }
    problems.sort_by_key(|p| {
        p.span
            .as_ref()
            .map_or((usize::MAX, usize::MAX), |s| (s.start, s.end))
    });
    problems.retain(|p| !p.consequence);
    if let [only] = &problems[..] {
        return Err(located(only.message.clone(), only.key(), only.span.clone()));
    }
    Err(ConfigError::Invalid {
        file: PathBuf::from(file),
        problems: problems
            .into_iter()
            .map(|p| {
                let line = p.span.as_ref().map(|s| line_column(text, s.start).0);
                Problem::message(p.key().unwrap_or_default(), p.message).at_line(line)
            })
            .collect(),
    })
}

/// One step of a key path: a table key or an array index.
#[derive(Debug, Clone, PartialEq, Eq)]
enum PathStep {
    Key(String),
    Index(usize),
}

/// A value that does not fit its key, with the path to it.
#[derive(Debug)]
struct ParseProblem {
    path: Vec<PathStep>,
    message: String,
    span: Option<std::ops::Range<usize>>,
    /// Found only because an earlier problem's key was dropped.
    consequence: bool,
}

impl ParseProblem {
    fn new(e: serde_path_to_error::Error<toml::de::Error>) -> Self {
        use serde_path_to_error::Segment;
        let mut path: Vec<PathStep> = e
            .path()
            .iter()
            .filter_map(|segment| match segment {
                Segment::Map { key } => Some(PathStep::Key(key.clone())),
                Segment::Seq { index } => Some(PathStep::Index(*index)),
                Segment::Enum { .. } | Segment::Unknown => None,
            })
            .collect();
        let inner = e.into_inner();
        let mut message = inner.message();
        // A table read through a buffer (a reference, tagged by `kind`) names the rest of the
        // path in its message: `[1]: `at`: invalid type ...`.
        loop {
            if let Some(rest) = message.strip_prefix('[')
                && let Some((index, rest)) = rest.split_once("]: ")
                && let Ok(index) = index.parse()
            {
                path.push(PathStep::Index(index));
                message = rest;
            } else if let Some(rest) = message.strip_prefix('`')
                && let Some((key, rest)) = rest.split_once("`: ")
                && !key.contains('`')
            {
                path.push(PathStep::Key(key.to_owned()));
                message = rest;
            } else {
                break;
            }
        }
        let message = message.to_owned();
        // An unknown key is reported at its table: the key is in the message.
        if let Some(rest) = message.strip_prefix("unknown field `")
            && let Some((name, _)) = rest.split_once('`')
            && path.last() != Some(&PathStep::Key(name.to_owned()))
        {
            path.push(PathStep::Key(name.to_owned()));
        }
        ParseProblem {
            path,
            message: plain_types(&message),
            span: inner.span(),
            consequence: false,
        }
    }

    /// An unknown key that is a known key with its unit in the name (`watchdog-ms`, the
    /// convention the file does not use: every duration and frequency is a string with its
    /// unit) is explained by naming the key and the form, with the old value as the example.
    fn explain_renamed(&mut self, doc: &toml::Table) {
        let Some(rest) = self.message.strip_prefix("unknown field `") else {
            return;
        };
        let Some((name, expected)) = rest.split_once('`') else {
            return;
        };
        let Some((new, unit)) = renamed_key(name, expected) else {
            return;
        };
        let example = match value_at(doc, &self.path) {
            Some(toml::Value::Integer(v)) => format!("{v}{unit}"),
            Some(toml::Value::Float(v)) => format!("{v}{unit}"),
            _ => format!("1{unit}"),
        };
        self.message = format!(
            "this key is now `{new}` with a unit, e.g. {new} = \"{example}\" (every duration \
             and frequency is a string with its unit)"
        );
    }

    /// The dotted key (`controller.switch[0].at`), `None` at the top.
    fn key(&self) -> Option<String> {
        let mut key = String::new();
        for step in &self.path {
            match step {
                PathStep::Key(k) if key.is_empty() => key.push_str(k),
                PathStep::Key(k) => {
                    key.push('.');
                    key.push_str(k);
                }
                PathStep::Index(i) => key.push_str(&format!("[{i}]")),
            }
        }
        (!key.is_empty()).then_some(key)
    }
}

/// The key that replaces `name` and the unit its value takes, when `name` is a key of the
/// table (listed in serde's `expected` text) with a unit suffix: `watchdog-ms` is `watchdog`
/// with `ms`, `sample-rate-hz` is `sample-rate` with `Hz`.
fn renamed_key(name: &str, expected: &str) -> Option<(String, &'static str)> {
    const SUFFIXES: [(&str, &str); 6] = [
        ("-ns", "ns"),
        ("-us", "us"),
        ("-ms", "ms"),
        ("-s", "s"),
        ("-hz", "Hz"),
        ("-khz", "kHz"),
    ];
    SUFFIXES.iter().find_map(|(suffix, unit)| {
        let new = name.strip_suffix(suffix)?;
        expected
            .contains(&format!("`{new}`"))
            .then(|| (new.to_owned(), *unit))
    })
}

/// The value at `path` in `doc`.
fn value_at<'a>(doc: &'a toml::Table, path: &[PathStep]) -> Option<&'a toml::Value> {
    let (PathStep::Key(first), rest) = path.split_first()? else {
        return None;
    };
    let mut value = doc.get(first)?;
    for step in rest {
        value = match (step, value) {
            (PathStep::Key(k), toml::Value::Table(t)) => t.get(k)?,
            (PathStep::Index(i), toml::Value::Array(a)) => a.get(*i)?,
            _ => return None,
        };
    }
    Some(value)
}

/// serde's type names (`u64`, `f64`, `a sequence`) in the words of the file's format.
fn plain_types(message: &str) -> String {
    let mut message = message.to_owned();
    for (rust, plain) in [
        ("expected usize", "expected a whole number (0 or more)"),
        ("expected u64", "expected a whole number (0 or more)"),
        ("expected u32", "expected a whole number (0 or more)"),
        ("expected u16", "expected a whole number (0 or more)"),
        ("expected u8", "expected a whole number (0 to 255)"),
        ("expected i64", "expected a whole number"),
        ("expected i32", "expected a whole number"),
        ("expected f64", "expected a number"),
        ("expected f32", "expected a number"),
        ("expected a sequence", "expected an array"),
        ("expected a boolean", "expected true or false"),
        ("invalid type: sequence", "invalid type: array"),
        ("invalid type: map", "invalid type: table"),
        ("integer `", "`"),
        ("floating point `", "`"),
    ] {
        message = message.replace(rust, plain);
    }
    if let Some(start) = message.find("expected struct ") {
        let end = message[start + 16..]
            .find(|c: char| !c.is_alphanumeric())
            .map_or(message.len(), |e| start + 16 + e);
        message.replace_range(start..end, "expected a table");
    }
    message
}

/// Removes the value at `path`; false when there is none (or the path is the whole file).
fn remove_path(doc: &mut toml::Table, path: &[PathStep]) -> bool {
    let Some((last, parents)) = path.split_last() else {
        return false;
    };
    let mut value: &mut toml::Value = match parents.first() {
        None => {
            return match last {
                PathStep::Key(k) => doc.remove(k).is_some(),
                PathStep::Index(_) => false,
            };
        }
        Some(PathStep::Key(k)) => match doc.get_mut(k) {
            Some(v) => v,
            None => return false,
        },
        Some(PathStep::Index(_)) => return false,
    };
    for step in &parents[1..] {
        let next = match (step, value) {
            (PathStep::Key(k), toml::Value::Table(t)) => t.get_mut(k),
            (PathStep::Index(i), toml::Value::Array(a)) => a.get_mut(*i),
            _ => None,
        };
        match next {
            Some(v) => value = v,
            None => return false,
        }
    }
    match (last, value) {
        (PathStep::Key(k), toml::Value::Table(t)) => t.remove(k).is_some(),
        // The later elements move up one: their problems are still found, one index lower.
        (PathStep::Index(i), toml::Value::Array(a)) if *i < a.len() => {
            a.remove(*i);
            true
        }
        _ => false,
    }
}

/// Where `path` is written in the file (its key), to give each problem its line.
fn span_of(table: &toml::de::DeTable<'_>, path: &[PathStep]) -> Option<std::ops::Range<usize>> {
    let (PathStep::Key(first), rest) = path.split_first()? else {
        return None;
    };
    let (key, value) = table.get_key_value(first.as_str())?;
    let mut span = key.span();
    let mut value = value;
    for step in rest {
        value = match (step, value.get_ref()) {
            (PathStep::Key(k), toml::de::DeValue::Table(t)) => {
                let (key, v) = t.get_key_value(k.as_str())?;
                span = key.span();
                v
            }
            (PathStep::Index(i), toml::de::DeValue::Array(a)) => {
                let v = a.get(*i)?;
                span = v.span();
                v
            }
            _ => return Some(span),
        };
    }
    Some(span)
}

/// 1-based line and column of a byte offset.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = text.get(..offset).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}
