//! The sweep description and its expansion into runs.
//!
//! A sweep is a base experiment file, fixed overrides, a grid of parameter values (every
//! combination is one *point*), a number of seeds per point, an optional baseline for the
//! normalized IAE and what to plot. It comes from a `[sweep]` table in its own TOML file, from
//! `--grid`/`--seeds` flags on an experiment file, or both (flags add to the file's grid):
//!
//! ```toml
//! [sweep]
//! experiment = "default.toml"          # relative to this file
//! seeds = 3                            # run.seed, run.seed + 1, ... (or a list: [21, 22])
//! set = ["run.duration=15s"]           # applied to every run
//!
//! [[sweep.grid]]                       # `+` links keys: both take each value
//! key = "network.uplink.juggle+network.downlink.juggle"
//! values = [0, 5, 10, 15]
//!
//! [[sweep.grid]]
//! key = "controller.strategy"
//! values = ["gpc-ncs", "gpc-local"]
//!
//! [sweep.baseline]                     # normalized IAE against the same run made local
//! set = ["controller.strategy=gpc-local"]  # (BASELINE_NETWORK, local_offsets_us), plus these
//!
//! [sweep.plot]
//! x = "round-trip-ms.mean"             # a grid key or a metric (default: the first grid key)
//! metric = "niae.0"                    # default: niae.0 with a baseline, else iae.0
//! along = "network.uplink.juggle+network.downlink.juggle"  # x a metric: the key that moves
//!                                      # along a line (default: the first grid key)
//! ```

use std::path::{Path, PathBuf};

use ncs_experiment::{ConfigError, Experiment, Override};
use serde::Deserialize;
use toml::{Table, Value};

use crate::report::ReportError;

/// The baseline's `[network]`: a direct link, 230 µs each way and nothing else, as `ncs sim
/// --baseline` uses (the thesis's directly connected nodes: 0.459 ms mean delay, thesis §2.3,
/// Fig. 2.4(a), taken as the round trip). Not zero: with zero delay a plan arrives at the instant it is
/// stamped, and the sign of the controller's clock error would decide whether `tau_ca` rounds
/// to 0 or 1 step, and with it the baseline's horizon.
pub const BASELINE_NETWORK: &str =
    "[uplink.profile.delay]\nbase = \"230us\"\n\n[downlink.profile.delay]\nbase = \"230us\"\n";

/// The controller's tick offset of the local baseline at least (µs): sample `k` (read at
/// `epoch + k h`, 40 µs of DAQ round trip, 230 µs of link) is in before controller tick `k`.
pub const LOCAL_CONTROLLER_OFFSET_US: u64 = 500;
/// The actuator's tick offset after the controller's in the local baseline (µs): plan `k`
/// (sent at controller tick `k`, 230 µs of link) is in before actuator tick `k`.
pub const LOCAL_ACTUATOR_LAG_US: u64 = 500;

/// The tick offsets (controller, actuator) in µs of the zero-delay local baseline of a run
/// whose controller ticks `controller_offset_us` after `epoch + k h`: the controller keeps its
/// offset (at least [`LOCAL_CONTROLLER_OFFSET_US`]) and the actuator ticks
/// [`LOCAL_ACTUATOR_LAG_US`] after it. Over [`BASELINE_NETWORK`] the loop then has no whole
/// step of delay in either direction (`tau_sc = tau_ca = 0`, `Hu = alpha + beta`): the output
/// sampled at `k h` decides the input applied from tick `k`, the local, non-networked loop
/// that thesis §3.3.1 normalizes by (the ARX plants latch the input at `(k + 1) h`, as for
/// an actuator on the sample grid).
pub fn local_offsets_us(controller_offset_us: u64) -> (u64, u64) {
    let controller = controller_offset_us.max(LOCAL_CONTROLLER_OFFSET_US);
    (controller, controller.saturating_add(LOCAL_ACTUATOR_LAG_US))
}

/// One grid axis: a key and its values.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct GridAxis {
    /// Dotted key, as for `--set`; several keys joined by `+` take the same value together
    /// (`network.uplink.juggle+network.downlink.juggle`: the thesis's J both ways).
    pub key: String,
    /// Values, as TOML values.
    pub values: Vec<Value>,
}

impl GridAxis {
    /// Parses `KEY=V1,V2,...` (each value read as in `--set`: TOML, or else a string).
    pub fn parse(text: &str) -> Result<GridAxis, String> {
        let (key, values) = text
            .split_once('=')
            .ok_or_else(|| format!("--grid {text:?}: expected KEY=V1,V2,..."))?;
        let key = key.trim();
        let values: Vec<Value> = values
            .split(',')
            .map(|v| {
                Override::parse(&format!("{key}={}", v.trim()))
                    .map(|o| o.value)
                    .map_err(|e| e.to_string())
            })
            .collect::<Result<_, _>>()?;
        if key.is_empty() || values.is_empty() {
            return Err(format!("--grid {text:?}: expected KEY=V1,V2,..."));
        }
        Ok(GridAxis {
            key: key.to_owned(),
            values,
        })
    }
}

/// Seeds: a count from the file's `run.seed` on, or a list.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum Seeds {
    /// `n` seeds: `run.seed`, `run.seed + 1`, ...
    Count(u64),
    /// These seeds.
    List(Vec<u64>),
}

impl Default for Seeds {
    fn default() -> Self {
        Seeds::Count(1)
    }
}

/// `[sweep.baseline]`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct BaselineSpec {
    /// Overrides on top of the run's own once `[network]` is the direct link.
    #[serde(default)]
    pub set: Vec<String>,
}

/// `[sweep.plot]`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PlotSpec {
    /// X axis: a grid key or a metric name.
    pub x: Option<String>,
    /// Y axis: a metric name.
    pub metric: Option<String>,
    /// The grid key that varies along each line when `x` is a metric (default: the first
    /// grid key); the other keys make one line per setting.
    pub along: Option<String>,
}

/// The `[sweep]` table.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SweepSpec {
    /// The base experiment file (relative to the sweep file).
    pub experiment: Option<PathBuf>,
    /// Seeds per point.
    #[serde(default)]
    pub seeds: Seeds,
    /// Overrides for every run.
    #[serde(default)]
    pub set: Vec<String>,
    /// The grid.
    #[serde(default)]
    pub grid: Vec<GridAxis>,
    /// The baseline, if any.
    pub baseline: Option<BaselineSpec>,
    /// The plot.
    #[serde(default)]
    pub plot: PlotSpec,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    sweep: SweepSpec,
}

/// A sweep ready to expand: the base experiment's text and the spec.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The base experiment file.
    pub experiment_file: PathBuf,
    /// Its text.
    pub experiment_text: String,
    /// What to vary.
    pub spec: SweepSpec,
}

/// One run of the sweep.
#[derive(Debug, Clone)]
pub struct RunSpec {
    /// Directory name inside the sweep's output, e.g. `p003-s2`.
    pub name: String,
    /// Grid point index.
    pub point: usize,
    /// The grid values of the point, in grid order.
    pub params: Vec<(String, Value)>,
    /// The seed.
    pub seed: u64,
    /// The resolved experiment.
    pub experiment: Experiment,
    /// Index into [`Expansion::baselines`], if the sweep has a baseline.
    pub baseline: Option<usize>,
}

/// A baseline run shared by every run with the same resolved baseline experiment.
#[derive(Debug, Clone)]
pub struct BaselineRun {
    /// Directory name inside the sweep's output, e.g. `baseline-00`.
    pub name: String,
    /// The resolved experiment.
    pub experiment: Experiment,
}

/// Every run of a sweep.
#[derive(Debug, Clone)]
pub struct Expansion {
    /// The runs, point by point, seeds innermost.
    pub runs: Vec<RunSpec>,
    /// The distinct baselines.
    pub baselines: Vec<BaselineRun>,
    /// Grid keys, in order.
    pub keys: Vec<String>,
}

/// 1-based line of a byte offset.
fn line_of(text: &str, offset: usize) -> usize {
    text.get(..offset).unwrap_or(text).matches('\n').count() + 1
}

fn read(path: &Path) -> Result<String, ReportError> {
    std::fs::read_to_string(path).map_err(|source| ReportError::Read {
        file: path.to_owned(),
        source,
    })
}

impl Plan {
    /// Reads `file`: a sweep file (with a `[sweep]` table) or an experiment file (the grid
    /// then comes from flags).
    pub fn load(file: &Path) -> Result<Plan, ReportError> {
        let text = read(file)?;
        let table: Table = toml::from_str(&text).map_err(|e| {
            let line = e.span().map_or(1, |s| line_of(&text, s.start));
            ReportError::malformed(file, line, e.message().to_owned())
        })?;
        if !table.contains_key("sweep") {
            return Ok(Plan {
                experiment_file: file.to_owned(),
                experiment_text: text,
                spec: SweepSpec::default(),
            });
        }
        let parsed: SweepFile = toml::from_str(&text).map_err(|e| {
            let line = e.span().map_or(1, |s| line_of(&text, s.start));
            ReportError::malformed(file, line, format!("[sweep]: {}", e.message()))
        })?;
        let spec = parsed.sweep;
        let Some(relative) = &spec.experiment else {
            return Err(ReportError::malformed(
                file,
                1,
                "[sweep] needs `experiment = \"FILE\"` (the base experiment file)",
            ));
        };
        let experiment_file = file.parent().unwrap_or(Path::new(".")).join(relative);
        let experiment_text = read(&experiment_file)?;
        Ok(Plan {
            experiment_file,
            experiment_text,
            spec,
        })
    }

    /// Every grid point: the cartesian product of the axes, the last axis varying fastest.
    pub fn points(&self) -> Vec<Vec<(String, Value)>> {
        let mut points: Vec<Vec<(String, Value)>> = vec![Vec::new()];
        for axis in &self.spec.grid {
            points = points
                .into_iter()
                .flat_map(|p| {
                    axis.values.iter().map(move |v| {
                        let mut q = p.clone();
                        q.push((axis.key.clone(), v.clone()));
                        q
                    })
                })
                .collect();
        }
        points
    }

    /// The experiment with `overrides`, and when `direct_link` the local baseline: over
    /// [`BASELINE_NETWORK`] with the tick offsets of [`local_offsets_us`].
    fn resolve(
        &self,
        overrides: &[Override],
        direct_link: bool,
    ) -> Result<Experiment, ConfigError> {
        let file = &self.experiment_file;
        let mut doc: Table = match toml::from_str(&self.experiment_text) {
            Ok(doc) => doc,
            Err(_) => return Experiment::from_toml_str(&self.experiment_text, file),
        };
        for o in overrides {
            o.apply(&mut doc).map_err(|e| ConfigError::Parse {
                file: file.clone(),
                key: Some(o.key.join(".")),
                message: e.to_string(),
                line: None,
                column: None,
            })?;
        }
        if direct_link {
            let direct: Table = BASELINE_NETWORK.parse().map_err(|e| ConfigError::Parse {
                file: file.clone(),
                key: Some("network".into()),
                message: format!("the baseline network: {e}"),
                line: None,
                column: None,
            })?;
            doc.insert("network".into(), Value::Table(direct));
            let controller_offset = doc
                .get("controller")
                .and_then(|c| c.get("tick-offset"))
                .and_then(Value::as_str)
                .and_then(|v| ncs_experiment::units::parse_duration(v).ok())
                .and_then(|d| u64::try_from(d.as_nanos() / 1000).ok())
                .unwrap_or(0);
            let (controller, actuator) = local_offsets_us(controller_offset);
            for (section, value) in [("controller", controller), ("actuator", actuator)] {
                let table = doc
                    .entry(section)
                    .or_insert_with(|| Value::Table(Table::new()));
                if let Value::Table(table) = table {
                    table.insert("tick-offset".into(), Value::String(format!("{value}us")));
                }
            }
        }
        let text = toml::to_string(&doc).map_err(|e| ConfigError::Parse {
            file: file.clone(),
            key: None,
            message: format!("cannot apply the overrides: {e}"),
            line: None,
            column: None,
        })?;
        Experiment::from_toml_str(&text, file)
    }

    /// Expands into runs; every run's experiment is resolved and checked here, so a bad
    /// value fails before anything runs, naming the point.
    pub fn expand(&self) -> Result<Expansion, ReportError> {
        let parse = |texts: &[String]| -> Result<Vec<Override>, ReportError> {
            texts
                .iter()
                .map(|t| {
                    Override::parse(t).map_err(|e| ReportError::Sweep {
                        file: self.experiment_file.clone(),
                        message: e.to_string(),
                    })
                })
                .collect()
        };
        let fixed = parse(&self.spec.set)?;
        let base_seed = self
            .resolve(&fixed, false)
            .map_err(ConfigError::without_positions)?
            .run
            .seed;
        let seeds: Vec<u64> = match &self.spec.seeds {
            Seeds::Count(0) => {
                return Err(ReportError::Sweep {
                    file: self.experiment_file.clone(),
                    message: "seeds = 0 (--seeds or [sweep] seeds): expected at least 1 seed \
                              per grid point"
                        .to_owned(),
                });
            }
            Seeds::Count(n) => (0..*n).map(|i| base_seed.wrapping_add(i)).collect(),
            Seeds::List(list) if !list.is_empty() => list.clone(),
            Seeds::List(_) => vec![base_seed],
        };
        let baseline_set = match &self.spec.baseline {
            Some(b) => Some(parse(&b.set)?),
            None => None,
        };
        let mut runs = Vec::new();
        let mut baselines: Vec<BaselineRun> = Vec::new();
        let mut baseline_texts: Vec<String> = Vec::new();
        for (point, params) in self.points().into_iter().enumerate() {
            for &seed in &seeds {
                let mut overrides = fixed.clone();
                for (keys, value) in &params {
                    for key in keys.split('+') {
                        overrides.push(Override {
                            key: key.trim().split('.').map(str::to_owned).collect(),
                            value: value.clone(),
                        });
                    }
                }
                overrides.push(Override {
                    key: vec!["run".into(), "seed".into()],
                    value: Value::Integer(i64::try_from(seed).unwrap_or(i64::MAX)),
                });
                let name = format!("p{point:03}-s{seed}");
                let experiment =
                    self.resolve(&overrides, false)
                        .map_err(|e| ReportError::Sweep {
                            file: self.experiment_file.clone(),
                            message: format!(
                                "run {name} ({}): {}",
                                describe(&params),
                                e.without_positions()
                            ),
                        })?;
                let baseline = match &baseline_set {
                    Some(extra) => {
                        let mut o = overrides.clone();
                        o.extend(extra.iter().cloned());
                        let base = self.resolve(&o, true).map_err(|e| ReportError::Sweep {
                            file: self.experiment_file.clone(),
                            message: format!("baseline of run {name}: {}", e.without_positions()),
                        })?;
                        let text = base.to_resolved_toml().unwrap_or_default();
                        Some(match baseline_texts.iter().position(|t| *t == text) {
                            Some(i) => i,
                            None => {
                                baseline_texts.push(text);
                                baselines.push(BaselineRun {
                                    name: format!("baseline-{:02}", baselines.len()),
                                    experiment: base,
                                });
                                baselines.len() - 1
                            }
                        })
                    }
                    None => None,
                };
                runs.push(RunSpec {
                    name,
                    point,
                    params: params.clone(),
                    seed,
                    experiment,
                    baseline,
                });
            }
        }
        Ok(Expansion {
            runs,
            baselines,
            keys: self.spec.grid.iter().map(|a| a.key.clone()).collect(),
        })
    }
}

/// `key=value, key=value` of a point.
pub fn describe(params: &[(String, Value)]) -> String {
    if params.is_empty() {
        return "no grid".into();
    }
    params
        .iter()
        .map(|(k, v)| format!("{k}={}", value_text(v)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A TOML value as written on a command line (strings unquoted).
pub fn value_text(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_flags_are_typed_like_set() {
        let axis = GridAxis::parse("network.downlink.juggle=0, 5,15").unwrap();
        assert_eq!(axis.key, "network.downlink.juggle");
        assert_eq!(
            axis.values,
            vec![Value::Integer(0), Value::Integer(5), Value::Integer(15)]
        );
        let axis = GridAxis::parse("controller.strategy=gpc-ncs,gpc-local").unwrap();
        assert_eq!(axis.values[1], Value::String("gpc-local".into()));
        assert!(GridAxis::parse("no-equals").is_err());
    }
}
