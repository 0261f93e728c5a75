//! The impairment profile: what one direction of one flow does to its packets.
//!
//! These are the serde types that the experiment file's `[network]` section embeds. Parsing
//! rejects unknown keys and malformed values (with the key and the accepted forms, see
//! [`crate::units`]); [`Profile::check`] then reports combinations that parse but make no sense,
//! such as a reorder probability with no delay to reorder against (which `tc` refuses too).
//!
//! Every knob keeps netem's meaning unless its doc comment says otherwise; `docs/netem-relay.md`
//! lists each difference and why.
//!
//! ```toml
//! [delay]
//! base = "10ms"
//! jitter = "1ms"
//! distribution = "normal"
//! correlation = "25%"       # a true AR(1) correlation, not netem's
//! preserve-order = true
//!
//! [loss]
//! model = "gilbert-elliott"
//! mean-loss = "5%"
//! mean-burst = 3.0
//!
//! [link]
//! rate = "10mbit"
//! limit-bytes = 2048
//! cross-traffic = { rate = "8mbit", packet-size = 1000 }
//! ```

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

pub use crate::trace_csv::TraceUnit;
use crate::units::{Probability, Rate, Span};

/// One direction's impairments. The default impairs nothing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Profile {
    /// Delay, jitter and ordering.
    #[serde(default)]
    pub delay: DelayConfig,
    /// The loss model.
    #[serde(default)]
    pub loss: LossConfig,
    /// Duplication (netem `duplicate PERCENT [CORR]`).
    #[serde(default)]
    pub duplicate: ChanceConfig,
    /// Corruption: flip one random bit of the payload (netem `corrupt PERCENT [CORR]`).
    #[serde(default)]
    pub corrupt: ChanceConfig,
    /// Reordering with netem's `gap` semantics.
    #[serde(default)]
    pub reorder: ReorderConfig,
    /// A rate-limited bottleneck with a bounded queue, optionally shared with cross traffic.
    #[serde(default)]
    pub link: Option<LinkConfig>,
    /// The thesis's FIFO step channel (Ch. 4): forwards its oldest packet on each arrival.
    #[serde(default)]
    pub step_fifo: Option<StepFifoConfig>,
    /// Datagrams longer than this are dropped and counted as oversize.
    #[serde(default = "default_max_packet_size")]
    pub max_packet_size: usize,
}

fn default_max_packet_size() -> usize {
    65_535
}

impl Default for Profile {
    fn default() -> Self {
        Profile {
            delay: DelayConfig::default(),
            loss: LossConfig::default(),
            duplicate: ChanceConfig::default(),
            corrupt: ChanceConfig::default(),
            reorder: ReorderConfig::default(),
            link: None,
            step_fifo: None,
            max_packet_size: default_max_packet_size(),
        }
    }
}

/// Delay, jitter and ordering.
///
/// The applied delay is `base + jitter * X`, with `X` from [`Distribution`] in netem's
/// parameterisation (so `jitter` is netem's `JITTER`: the standard deviation for `normal`, the
/// half-width for `uniform`), or `base + sample` from a histogram or a trace. Negative results
/// are clamped to zero.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct DelayConfig {
    /// The constant part (netem `delay TIME`).
    #[serde(default)]
    pub base: Span,
    /// The jitter scale (netem `JITTER`).
    #[serde(default)]
    pub jitter: Span,
    /// The jitter's distribution. The default is uniform, as in the kernel (the man page's
    /// "default is normal" is wrong: without a table the kernel draws uniformly).
    #[serde(default)]
    pub distribution: Distribution,
    /// AR(1) coefficient of successive jitter values; the variance stays `jitter²` (unlike
    /// netem's correlation, which shrinks it). See `docs/netem-relay.md`.
    #[serde(default)]
    pub correlation: Probability,
    /// Never let a packet overtake an earlier one: release time is at least the previous
    /// release time. Netem has no such switch and silently reorders under jitter.
    #[serde(default)]
    pub preserve_order: bool,
    /// An empirical delay histogram, added to `base` (exclusive with `jitter` and `trace`).
    #[serde(default)]
    pub histogram: Option<HistogramConfig>,
    /// Per-packet delays replayed in order, added to `base` (exclusive with `jitter` and
    /// `histogram`).
    #[serde(default)]
    pub trace: Option<TraceConfig>,
}

/// Jitter distributions, each standardised the way netem's tables are.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum Distribution {
    /// Uniform on `[base - jitter, base + jitter)` (netem's table-less default).
    #[default]
    Uniform,
    /// Normal with standard deviation `jitter`.
    Normal,
    /// netem's pareto: `(P - 1.5) * 4/3` with `P` Pareto(α = 3, x_m = 1); mean 0, standard
    /// deviation `2/√3 · jitter` (netem's table clips it at `+4 jitter`; we do not).
    Pareto,
    /// netem's paretonormal: the quantile mix `0.25 Φ⁻¹(u) + 0.75 pareto⁻¹(u)` of one uniform.
    Paretonormal,
    /// Laplace with standard deviation `jitter` (not in netem).
    Laplace,
}

/// An empirical delay distribution: `weights[i]` is the relative frequency of delays in
/// `[edges[i], edges[i+1])`, sampled uniformly within the bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct HistogramConfig {
    /// Bin edges, increasing; one more than `weights`.
    pub edges: Vec<Span>,
    /// Non-negative relative weights, not all zero.
    pub weights: Vec<f64>,
}

/// A per-packet delay trace.
///
/// From a CSV file (`file`, read by the shell through [`Profile::load_traces`], so the engine
/// never touches the file system) or inline `samples`. In a CSV, `column` picks the column by
/// header name (default: the first column); values are numbers in `unit`; an empty cell or
/// `lost` drops that packet, so a path measured by `netprobe` replays with its losses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct TraceConfig {
    /// Path of a CSV file.
    #[serde(default)]
    pub file: Option<String>,
    /// Inline delays.
    #[serde(default)]
    pub samples: Option<Vec<Span>>,
    /// Column name in the CSV header.
    #[serde(default)]
    pub column: Option<String>,
    /// Unit of the CSV numbers.
    #[serde(default)]
    pub unit: TraceUnit,
    /// What to do after the last value.
    #[serde(default)]
    pub at_end: TraceEnd,
    /// The loaded per-packet delays in ns (`None` = lost); filled by [`Profile::load_traces`].
    #[serde(skip)]
    pub loaded: Option<Arc<Vec<Option<u64>>>>,
}

/// Behaviour of a trace after its last value.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum TraceEnd {
    /// Start again from the first value.
    #[default]
    Loop,
    /// Keep applying the last value.
    Hold,
}

/// The loss model, selected by `model = "..."`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "model", rename_all = "kebab-case")]
pub enum LossConfig {
    /// No loss.
    #[default]
    None,
    /// Independent loss (netem `loss random PERCENT [CORR]`).
    Bernoulli(BernoulliConfig),
    /// Two-state Gilbert-Elliott (netem `loss gemodel p r 1-h 1-k`).
    GilbertElliott(GilbertElliottConfig),
    /// netem's 4-state Markov model (`loss state p13 p31 p32 p23 p14`).
    FourState(FourStateConfig),
    /// A repeating deterministic pattern: `"011"` delivers, drops, drops, and repeats.
    Pattern(PatternConfig),
}

/// Independent loss.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct BernoulliConfig {
    /// Loss probability.
    pub probability: Probability,
    /// netem's correlation (a mix of successive uniforms). Kept for compatibility; netem itself
    /// calls it deprecated, and it lowers the effective loss rate. Prefer Gilbert-Elliott.
    #[serde(default)]
    pub correlation: Probability,
}

/// Gilbert-Elliott: good and bad states with their own loss probabilities.
///
/// Give either `p` and `r` (and optionally `loss-in-bad`, `loss-in-good`), or `mean-loss` and
/// `mean-burst` (a simple Gilbert model: `loss-in-bad = 1`, `loss-in-good = 0`, so the loss
/// runs are the bad-state sojourns: `r = 1 / mean-burst`, `p = r · L / (1 - L)`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct GilbertElliottConfig {
    /// Good → bad transition probability per packet.
    #[serde(default)]
    pub p: Option<Probability>,
    /// Bad → good transition probability per packet (netem's default `1 - p`).
    #[serde(default)]
    pub r: Option<Probability>,
    /// Loss probability in the bad state, netem's `1-h` (default 100 %).
    #[serde(default)]
    pub loss_in_bad: Option<Probability>,
    /// Loss probability in the good state, netem's `1-k` (default 0 %).
    #[serde(default)]
    pub loss_in_good: Option<Probability>,
    /// Mean loss rate (alternative parameterisation).
    #[serde(default)]
    pub mean_loss: Option<Probability>,
    /// Mean length of a loss burst in packets, ≥ 1 (alternative parameterisation).
    #[serde(default)]
    pub mean_burst: Option<f64>,
}

/// Resolved Gilbert-Elliott parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GilbertElliottParams {
    /// Good → bad.
    pub p: f64,
    /// Bad → good.
    pub r: f64,
    /// Loss probability in the bad state (`1-h`).
    pub loss_in_bad: f64,
    /// Loss probability in the good state (`1-k`).
    pub loss_in_good: f64,
}

impl GilbertElliottParams {
    /// The stationary loss rate `(r·(1-k) + p·(1-h)) / (p + r)`.
    pub fn mean_loss(&self) -> f64 {
        if self.p + self.r == 0.0 {
            return self.loss_in_good;
        }
        (self.r * self.loss_in_good + self.p * self.loss_in_bad) / (self.p + self.r)
    }
}

impl GilbertElliottConfig {
    /// Resolve either parameterisation to `(p, r, 1-h, 1-k)`.
    pub fn params(&self) -> Result<GilbertElliottParams, ConfigError> {
        let invalid = |reason: &str| ConfigError::Invalid {
            key: "loss".into(),
            reason: reason.into(),
        };
        match (self.p, self.mean_loss, self.mean_burst) {
            (Some(p), None, None) => Ok(GilbertElliottParams {
                p: p.fraction(),
                r: self.r.map_or(1.0 - p.fraction(), Probability::fraction),
                loss_in_bad: self.loss_in_bad.map_or(1.0, Probability::fraction),
                loss_in_good: self.loss_in_good.map_or(0.0, Probability::fraction),
            }),
            (None, Some(loss), Some(burst)) => {
                if self.r.is_some() || self.loss_in_bad.is_some() || self.loss_in_good.is_some() {
                    return Err(invalid(
                        "mean-loss/mean-burst define a simple Gilbert model; do not also give r, loss-in-bad or loss-in-good",
                    ));
                }
                if !(burst.is_finite() && burst >= 1.0) {
                    return Err(invalid("mean-burst must be a number of packets >= 1"));
                }
                let loss = loss.fraction();
                if loss >= 1.0 {
                    return Err(invalid("mean-loss must be below 100%"));
                }
                let r = 1.0 / burst;
                let p = r * loss / (1.0 - loss);
                if p > 1.0 {
                    return Err(invalid(
                        "mean-loss too high for this mean-burst (needs a good-to-bad probability above 1)",
                    ));
                }
                Ok(GilbertElliottParams {
                    p,
                    r,
                    loss_in_bad: 1.0,
                    loss_in_good: 0.0,
                })
            }
            _ => Err(invalid(
                "gilbert-elliott needs either p (with optional r, loss-in-bad, loss-in-good) or both mean-loss and mean-burst",
            )),
        }
    }
}

/// netem's 4-state model. States: 1 good reception, 2 good reception within a burst, 3 burst
/// loss, 4 isolated loss. A packet is lost when the chain *enters or stays in* state 3 or 4.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct FourStateConfig {
    /// 1 → 3 (start of a burst).
    pub p13: Probability,
    /// 3 → 1 (end of a burst); netem's default `1 - p13`.
    #[serde(default)]
    pub p31: Option<Probability>,
    /// 3 → 2 (reception inside a burst).
    #[serde(default)]
    pub p32: Probability,
    /// 2 → 3 (loss inside a burst); netem's default 100 %.
    #[serde(default)]
    pub p23: Option<Probability>,
    /// 1 → 4 (isolated loss).
    #[serde(default)]
    pub p14: Probability,
}

/// Resolved 4-state parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FourStateParams {
    /// 1 → 3.
    pub p13: f64,
    /// 3 → 1.
    pub p31: f64,
    /// 3 → 2.
    pub p32: f64,
    /// 2 → 3.
    pub p23: f64,
    /// 1 → 4.
    pub p14: f64,
}

impl FourStateConfig {
    /// Fill netem's defaults.
    pub fn params(&self) -> FourStateParams {
        FourStateParams {
            p13: self.p13.fraction(),
            p31: self
                .p31
                .map_or(1.0 - self.p13.fraction(), Probability::fraction),
            p32: self.p32.fraction(),
            p23: self.p23.map_or(1.0, Probability::fraction),
            p14: self.p14.fraction(),
        }
    }
}

impl FourStateParams {
    /// The stationary loss rate (probability of being in state 3 or 4), from the chain's
    /// balance equations.
    pub fn stationary_loss(&self) -> f64 {
        // Unnormalised stationary weights with pi1 = 1:
        // pi4 = p14 pi1; pi3 (p31 + p32) = p13 pi1 + p23 pi2; pi2 p23 = p32 pi3.
        // => pi3 p31 = p13  (the p32/p23 exchange between 2 and 3 balances).
        let pi1 = 1.0;
        let pi4 = self.p14;
        if self.p31 == 0.0 {
            return if self.p13 > 0.0 {
                1.0
            } else {
                pi4 / (pi1 + pi4)
            };
        }
        if self.p23 == 0.0 && self.p32 > 0.0 && self.p13 > 0.0 {
            // State 2 cannot be left: the chain ends up receiving forever.
            return 0.0;
        }
        let pi3 = self.p13 / self.p31;
        let pi2 = if self.p23 > 0.0 {
            self.p32 * pi3 / self.p23
        } else {
            0.0
        };
        (pi3 + pi4) / (pi1 + pi2 + pi3 + pi4)
    }
}

/// A deterministic loss pattern.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PatternConfig {
    /// `0` = deliver, `1` = drop, repeated forever (the paper's dropout pattern `011011…`).
    pub pattern: String,
}

/// A probability with netem's optional correlation (duplication, corruption).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ChanceConfig {
    /// Per-packet probability.
    #[serde(default)]
    pub probability: Probability,
    /// netem's correlation of successive draws.
    #[serde(default)]
    pub correlation: Probability,
}

/// Reordering, netem's `reorder PERCENT [CORR] gap DISTANCE`.
///
/// The first `gap - 1` packets after a reordered one are always delayed; each later packet is
/// sent at once (delay zero, jumping the queue) with `probability`, and the count restarts after
/// each such packet. `gap` defaults to 1 (every packet a candidate) as `tc` sets it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ReorderConfig {
    /// Probability that a candidate packet is sent immediately.
    #[serde(default)]
    pub probability: Probability,
    /// netem's correlation of successive draws.
    #[serde(default)]
    pub correlation: Probability,
    /// netem's gap; 0 means 1.
    #[serde(default)]
    pub gap: u32,
}

/// A bottleneck link: FIFO serialisation at `rate` behind a bounded queue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct LinkConfig {
    /// Serialisation rate.
    pub rate: Rate,
    /// Bytes added to each packet's length on the wire (may be negative, as in netem).
    #[serde(default)]
    pub packet_overhead: i32,
    /// Tail-drop when the queued bytes (with this packet) would exceed this.
    #[serde(default)]
    pub limit_bytes: Option<u64>,
    /// Tail-drop when the queued packets (with this one) would exceed this.
    #[serde(default)]
    pub limit_packets: Option<u32>,
    /// Drop (cause "rate") a packet that would wait longer than this before transmission.
    #[serde(default)]
    pub max_sojourn: Option<Span>,
    /// Background traffic sharing the queue and the rate.
    #[serde(default)]
    pub cross_traffic: Option<CrossTrafficConfig>,
}

/// Background traffic through a [`LinkConfig`]'s queue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct CrossTrafficConfig {
    /// Offered load.
    pub rate: Rate,
    /// Size of each background packet in bytes (before overhead).
    pub packet_size: u32,
    /// Arrival process.
    #[serde(default)]
    pub arrivals: CrossArrivals,
}

/// Arrival process of cross traffic.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum CrossArrivals {
    /// Exponential inter-arrival times.
    #[default]
    Poisson,
    /// Evenly spaced.
    Constant,
}

/// The thesis's FIFO step channel (Ch. 4, §4.5): each arrival is pushed, then the oldest
/// packets are forwarded while more than `depth` are held, so a steady stream sees exactly
/// `depth` arrivals of delay ("steps").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct StepFifoConfig {
    /// Queue length d (0 = pass-through).
    pub depth: usize,
    /// Drop probability (see `drop-mode`).
    #[serde(default)]
    pub drop_probability: Probability,
    /// How drops are drawn.
    #[serde(default)]
    pub drop_mode: StepDropMode,
    /// Which entry a one-per-arrival drop removes.
    #[serde(default)]
    pub drop_selects: StepDropSelect,
}

/// Drop process of the FIFO step channel.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum StepDropMode {
    /// With `drop-probability`, remove one entry per arrival (the thesis: "at most one selected
    /// packet dropped per sampling interval").
    #[default]
    AtMostOnePerArrival,
    /// Each held entry is dropped independently with `drop-probability` at every arrival.
    EachEntry,
}

/// Which entry a one-per-arrival drop removes.
///
/// The default is `oldest`: the entry due for forwarding at this arrival is lost, so every
/// delivered packet still has exactly `depth` steps of delay and the effective delay is
/// `depth + (consecutive losses)`, mean `d + p/(1-p)`: 12 steps at d = 3, p = 90 %, close to the
/// thesis's measured ≈ 10.5 (§4.6.2). Dropping the `newest` instead (an earlier reading of
/// the thesis's "one selected packet") makes each later packet wait for `depth` *surviving*
/// arrivals, a mean delay of `d/(1-p)` and an effective delay of about 39 steps at d = 3, p = 90 %,
/// which the thesis's numbers rule out. See `docs/netem-relay.md`.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum StepDropSelect {
    /// The packet that just arrived.
    Newest,
    /// The packet that has waited longest (the one this arrival would forward).
    #[default]
    Oldest,
    /// A uniformly chosen entry.
    Random,
}

/// A schedule of named profiles (the thesis varied its network load every 200 samples).
///
/// Exactly one of `every`, `every-packets` or `at`. With `every`/`every-packets` the profiles
/// of `sequence` take turns (cycling if `repeat`, else the last one stays); with `at`, each
/// step's profile applies from its time on (the first step's profile also before it). Times
/// count from the schedule's origin (see `Impairment::with_schedule`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ScheduleConfig {
    /// The named profiles.
    pub profiles: BTreeMap<String, Profile>,
    /// Order of profiles for `every` and `every-packets`.
    #[serde(default)]
    pub sequence: Vec<String>,
    /// Switch to the next profile every so long.
    #[serde(default)]
    pub every: Option<Span>,
    /// Switch to the next profile every so many arrivals.
    #[serde(default)]
    pub every_packets: Option<u64>,
    /// Switch at listed times.
    #[serde(default)]
    pub at: Vec<ScheduleStep>,
    /// Cycle through `sequence` (default) or stay on its last profile.
    #[serde(default = "default_true")]
    pub repeat: bool,
}

fn default_true() -> bool {
    true
}

/// One entry of a timed schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ScheduleStep {
    /// Time from the schedule's origin.
    pub time: Span,
    /// Name of the profile.
    pub profile: String,
}

/// A profile or schedule that parses but cannot be run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// A value is out of its meaningful range.
    #[error("`{key}`: {reason}")]
    Invalid {
        /// The key, e.g. `delay.histogram`.
        key: String,
        /// What is wrong and what is expected.
        reason: String,
    },
    /// Keys that cannot be used together.
    #[error("`{first}` and `{second}` cannot be used together: {reason}")]
    Conflict {
        /// One key.
        first: &'static str,
        /// The other key.
        second: &'static str,
        /// Why.
        reason: &'static str,
    },
    /// A trace file could not be read or parsed.
    #[error("delay trace `{file}`: {reason}")]
    Trace {
        /// The file.
        file: String,
        /// What went wrong (with the line number where it applies).
        reason: String,
    },
    /// A schedule names a profile it does not define.
    #[error("schedule refers to unknown profile `{name}` (defined: {defined})")]
    UnknownProfile {
        /// The name used.
        name: String,
        /// The names defined.
        defined: String,
    },
}

/// A TOML profile or schedule that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{key}`: {message}")]
pub struct ParseError {
    /// The dotted path of the offending key (`.` for the document itself).
    pub key: String,
    /// What is wrong and what is accepted (with toml's line and column).
    pub message: String,
}

fn from_toml<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, ParseError> {
    let deserializer = toml::Deserializer::parse(text).map_err(|e| ParseError {
        key: ".".into(),
        message: e.to_string(),
    })?;
    serde_path_to_error::deserialize(deserializer).map_err(|e| ParseError {
        key: e.path().to_string(),
        message: e.into_inner().to_string(),
    })
}

fn invalid(key: &str, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        key: key.to_owned(),
        reason: reason.into(),
    }
}

impl Profile {
    /// Parse a profile from TOML, naming the offending key in errors (the experiment file
    /// embeds profiles in its own document; this is for standalone files and tools).
    pub fn from_toml_str(text: &str) -> Result<Profile, ParseError> {
        from_toml(text)
    }

    /// Report combinations that parse but cannot be run as intended.
    pub fn check(&self) -> Result<(), ConfigError> {
        let d = &self.delay;
        let kinds = [
            !d.jitter.is_zero(),
            d.histogram.is_some(),
            d.trace.is_some(),
        ];
        if kinds.iter().filter(|&&k| k).count() > 1 {
            return Err(ConfigError::Conflict {
                first: "delay.jitter",
                second: "delay.histogram / delay.trace",
                reason: "give one source of variable delay",
            });
        }
        if let Some(h) = &d.histogram {
            if h.weights.is_empty() || h.edges.len() != h.weights.len() + 1 {
                return Err(invalid(
                    "delay.histogram",
                    "needs n weights and n + 1 edges, n >= 1",
                ));
            }
            if h.edges.windows(2).any(|w| w[0] >= w[1]) {
                return Err(invalid(
                    "delay.histogram.edges",
                    "edges must increase strictly",
                ));
            }
            if h.weights.iter().any(|w| !(w.is_finite() && *w >= 0.0))
                || h.weights.iter().sum::<f64>() <= 0.0
            {
                return Err(invalid(
                    "delay.histogram.weights",
                    "weights must be finite, non-negative and not all zero",
                ));
            }
        }
        if let Some(t) = &d.trace {
            match (&t.file, &t.samples) {
                (Some(_), None) | (None, Some(_)) => {}
                _ => {
                    return Err(invalid(
                        "delay.trace",
                        "give exactly one of `file` or `samples`",
                    ));
                }
            }
            if t.samples.as_ref().is_some_and(Vec::is_empty) {
                return Err(invalid("delay.trace.samples", "needs at least one delay"));
            }
        }
        if !self.reorder.probability.is_zero() {
            if d.preserve_order {
                return Err(ConfigError::Conflict {
                    first: "reorder",
                    second: "delay.preserve-order",
                    reason: "preserve-order forbids the reordering that reorder asks for",
                });
            }
            if d.base.is_zero() && kinds.iter().all(|k| !k) {
                return Err(invalid(
                    "reorder",
                    "reordering needs some delay to jump over (tc refuses it too)",
                ));
            }
        } else if self.reorder.gap > 0 {
            return Err(invalid(
                "reorder.gap",
                "gap given without a reorder probability (tc refuses it too)",
            ));
        }
        match &self.loss {
            LossConfig::GilbertElliott(ge) => {
                ge.params()?;
            }
            LossConfig::FourState(fs) => {
                let p = fs.params();
                if p.p13 + p.p14 > 1.0 + 1e-12 {
                    return Err(invalid("loss", "p13 + p14 must not exceed 100%"));
                }
                if p.p31 + p.p32 > 1.0 + 1e-12 {
                    return Err(invalid("loss", "p31 + p32 must not exceed 100%"));
                }
            }
            LossConfig::Pattern(pc) => {
                if pc.pattern.is_empty() || !pc.pattern.chars().all(|c| c == '0' || c == '1') {
                    return Err(invalid(
                        "loss.pattern",
                        "a non-empty string of 0 (deliver) and 1 (drop), e.g. \"011\"",
                    ));
                }
            }
            LossConfig::None | LossConfig::Bernoulli(_) => {}
        }
        if let Some(link) = &self.link {
            if link.limit_packets == Some(0) {
                return Err(invalid("link.limit-packets", "must be at least 1"));
            }
            if let Some(ct) = &link.cross_traffic
                && ct.packet_size == 0
            {
                return Err(invalid(
                    "link.cross-traffic.packet-size",
                    "must be at least 1 byte",
                ));
            }
        }
        if self.max_packet_size == 0 {
            return Err(invalid("max-packet-size", "must be at least 1 byte"));
        }
        Ok(())
    }

    /// Read and parse the trace files this profile names, through `read` (the shell's file
    /// access; the engine itself never does I/O). Profiles with inline samples need no call.
    pub fn load_traces<E: core::fmt::Display>(
        &mut self,
        mut read: impl FnMut(&str) -> Result<String, E>,
    ) -> Result<(), ConfigError> {
        if let Some(trace) = &mut self.delay.trace
            && let Some(file) = &trace.file
        {
            let text = read(file).map_err(|e| ConfigError::Trace {
                file: file.clone(),
                reason: e.to_string(),
            })?;
            let values =
                crate::trace_csv::parse_trace_csv(&text, trace.column.as_deref(), trace.unit)
                    .map_err(|reason| ConfigError::Trace {
                        file: file.clone(),
                        reason,
                    })?;
            trace.loaded = Some(Arc::new(values));
        }
        Ok(())
    }
}

impl ScheduleConfig {
    /// Parse a schedule from TOML, naming the offending key in errors.
    pub fn from_toml_str(text: &str) -> Result<ScheduleConfig, ParseError> {
        from_toml(text)
    }

    /// Check the schedule and each of its profiles.
    pub fn check(&self) -> Result<(), ConfigError> {
        for (name, profile) in &self.profiles {
            profile.check().map_err(|e| match e {
                ConfigError::Invalid { key, reason } => ConfigError::Invalid {
                    key: format!("profiles.{name}.{key}"),
                    reason,
                },
                other => other,
            })?;
        }
        let known = |name: &str| -> Result<(), ConfigError> {
            if self.profiles.contains_key(name) {
                Ok(())
            } else {
                Err(ConfigError::UnknownProfile {
                    name: name.to_owned(),
                    defined: self.profiles.keys().cloned().collect::<Vec<_>>().join(", "),
                })
            }
        };
        let modes = [
            self.every.is_some(),
            self.every_packets.is_some(),
            !self.at.is_empty(),
        ];
        if modes.iter().filter(|&&m| m).count() != 1 {
            return Err(invalid(
                "schedule",
                "give exactly one of `every`, `every-packets` or `at`",
            ));
        }
        if self.at.is_empty() {
            if self.sequence.is_empty() {
                return Err(invalid(
                    "schedule.sequence",
                    "name the profiles to take turns",
                ));
            }
            for name in &self.sequence {
                known(name)?;
            }
            if self.every.is_some_and(Span::is_zero) || self.every_packets == Some(0) {
                return Err(invalid(
                    "schedule",
                    "the switching interval must be positive",
                ));
            }
        } else {
            for step in &self.at {
                known(&step.profile)?;
            }
            if self.at.windows(2).any(|w| w[0].time > w[1].time) {
                return Err(invalid("schedule.at", "times must not decrease"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_profile_parses_from_toml() {
        let p: Profile = toml::from_str(
            r#"
            max-packet-size = 1500
            [delay]
            base = "10ms"
            jitter = "1ms"
            distribution = "normal"
            correlation = "25%"
            preserve-order = true
            [loss]
            model = "gilbert-elliott"
            mean-loss = "5%"
            mean-burst = 3.0
            [duplicate]
            probability = "1%"
            [link]
            rate = "10mbit"
            limit-bytes = 2048
            cross-traffic = { rate = "8mbit", packet-size = 1000 }
            "#,
        )
        .unwrap();
        p.check().unwrap();
        assert_eq!(p.delay.base, Span::from_millis(10));
        assert_eq!(p.delay.distribution, Distribution::Normal);
        let LossConfig::GilbertElliott(ge) = &p.loss else {
            panic!()
        };
        let params = ge.params().unwrap();
        assert!((params.mean_loss() - 0.05).abs() < 1e-12);
        assert!((params.r - 1.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let e = toml::from_str::<Profile>("[delay]\nbase = \"10ms\"\nfoo = 1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("foo"), "{e}");
        let e = toml::from_str::<Profile>("[delay]\nbase = 10\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("base") && e.contains("ms"), "{e}");
        let e = toml::from_str::<Profile>("[loss]\nmodel = \"bernoulli\"\nprobability = \"5\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("probability") && e.contains('%'), "{e}");
        let e = toml::from_str::<Profile>(
            "[loss]\nmodel = \"bernoulli\"\nprobability = \"5%\"\nbogus = 1\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("bogus"), "{e}");
        let e = toml::from_str::<Profile>("[loss]\nmodel = \"magic\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("magic") && e.contains("bernoulli"), "{e}");
    }

    #[test]
    fn standalone_parsing_names_the_key_path() {
        let e = Profile::from_toml_str("[delay]\nbase = 10\n").unwrap_err();
        assert_eq!(e.key, "delay.base");
        assert!(e.message.contains("\"10ms\""), "{e}");
        let e = Profile::from_toml_str("[link]\nrate = \"10 furlongs\"\n").unwrap_err();
        assert_eq!(e.key, "link.rate");
        assert!(e.message.contains("mbit"), "{e}");
        let e = Profile::from_toml_str("[delay]\nbsae = \"1ms\"\n").unwrap_err();
        assert!(e.to_string().contains("bsae"), "{e}");
        let e = ScheduleConfig::from_toml_str("every = \"1s\"\n[profiles.a.delay]\nbase = \"x\"\n")
            .unwrap_err();
        assert_eq!(e.key, "profiles.a.delay.base");
    }

    #[test]
    fn check_reports_semantic_conflicts() {
        let mut p = Profile::default();
        p.reorder.probability = Probability::new(0.25).unwrap();
        assert!(p.check().is_err(), "reorder without delay");
        p.delay.base = Span::from_millis(10);
        p.check().unwrap();
        p.delay.preserve_order = true;
        assert!(matches!(p.check(), Err(ConfigError::Conflict { .. })));
        let p = Profile {
            loss: LossConfig::Pattern(PatternConfig {
                pattern: "01x".into(),
            }),
            ..Default::default()
        };
        assert!(p.check().is_err());
    }

    #[test]
    fn four_state_stationary_loss_reduces_to_bernoulli() {
        let p = FourStateConfig {
            p13: Probability::new(0.1).unwrap(),
            p31: None,
            p32: Probability::ZERO,
            p23: None,
            p14: Probability::ZERO,
        }
        .params();
        assert!((p.stationary_loss() - 0.1).abs() < 1e-12);
    }

    #[test]
    fn schedules_must_name_defined_profiles() {
        let s: ScheduleConfig = toml::from_str(
            r#"
            sequence = ["calm", "busy"]
            every = "2s"
            [profiles.calm.delay]
            base = "1ms"
            "#,
        )
        .unwrap();
        assert!(matches!(s.check(), Err(ConfigError::UnknownProfile { .. })));
    }
}
