//! The experiment file: one TOML file that describes a whole run, read by every daemon and by
//! the virtual-time testbed.
//!
//! The schema style holds for every section, now and later:
//! - every struct is `#[serde(rename_all = "kebab-case", deny_unknown_fields)]`, so a typo is an
//!   error, not a silently ignored key;
//! - every key has a named default function, so the defaults are documented in one place;
//! - values with units carry them (`"10ms"`, `"5%"`, see [`units`]);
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
mod sections;
pub mod units;

use std::path::{Path, PathBuf};

use ncs_protocol::CodecConfig;
use serde::{Deserialize, Serialize};

pub use clock::{ClockSection, ResyncPolicy, SimulatedClock};
pub use error::{ConfigError, EXIT_CONFIG, Problem};
pub use network::{NetworkSection, PathConfig, RelayBounds};
pub use nodes::{NodeAddress, NodeConfig, NodesSection, Role, Target};
pub use overrides::{Override, OverrideError};
pub use realtime::RealtimeSection;
pub use run::RunSection;

/// A whole experiment file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    pub fn load(path: impl AsRef<Path>) -> Result<Experiment, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            file: path.to_owned(),
            source,
        })?;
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
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            file: path.to_owned(),
            source,
        })?;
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
        Self::from_toml_str(&text, path).map_err(|e| match e {
            ConfigError::Parse {
                file, key, message, ..
            } => ConfigError::Parse {
                file,
                key,
                message,
                line: None,
                column: None,
            },
            other => other,
        })
    }

    /// Parse and check an experiment from text; `file` is used in error messages.
    pub fn from_toml_str(text: &str, file: impl AsRef<Path>) -> Result<Experiment, ConfigError> {
        let file = file.as_ref().to_owned();
        let mut experiment = parse(text, &file)?;
        experiment.resolve_key_file(&file);
        let mut problems = experiment.resolve_hinf_gains(&file);
        problems.extend(experiment.resolve_explicit_tree(&file));
        problems.extend(experiment.check());
        if problems.is_empty() {
            Ok(experiment)
        } else {
            Err(ConfigError::Invalid { file, problems })
        }
    }

    /// The codec configuration of `role`'s loop endpoint: its node id, the run id, the key when
    /// there is one, and its routes ([`NodesSection::routes`]).
    pub fn codec_config(&self, role: Role, key: Option<&ncs_protocol::Key>) -> CodecConfig {
        let config = CodecConfig::new(self.nodes.node(role).id, self.run.effective_run_id());
        let config = match key {
            Some(key) => config.with_key(key.clone()),
            None => config,
        };
        self.nodes.routes(role, config, self.actuator.report_to)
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
        self.realtime.check(self.run.period, &mut problems);
        problems
    }

    /// The resolved experiment, every default filled in, as TOML (written into each run
    /// directory so a run can be repeated exactly). It stands alone: the hinf gains are
    /// inline, and the key file and the explicit tree are named by absolute paths.
    pub fn to_resolved_toml(&self) -> Result<String, toml::ser::Error> {
        toml::to_string_pretty(self)
    }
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
    serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        located(inner.message().to_owned(), Some(key), inner.span())
    })
}

/// 1-based line and column of a byte offset.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = text.get(..offset).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}
