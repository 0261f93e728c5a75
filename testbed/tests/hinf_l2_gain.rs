//! The check of the `hinf` certificate that cannot be tuned (V6 in
//! `docs/hinf.md`): run the sampled-data loop in virtual time and measure
//! the L2 gain it achieves, `‖e‖₂ / ‖ω‖₂` with `e = y_p − y_r` and `ω = [w; r]`, from zero
//! initial conditions. Any such ratio is a lower bound of the loop's true L2 gain, so it must
//! stay below the γ that Theorem 1 certified for the gain (the `gamma` of the gains file
//! written by `ncs design hinf`): if it does not, the certificate is wrong.
//!
//! What is simulated is the whole testbed loop with the paper's Example 1 gains (the three
//! cases of `configs/hinf-example1-case{1,2,3}.toml`): the DC motor as a full-state plant,
//! sensor samples and control packets through the relay's impairment engine, the hinf
//! strategy's own reference model, and an actuator holding the newest input, either the
//! default time-triggered one or the paper's event-driven zero-order hold (`apply =
//! "on-arrival"`). Nothing here is taken from the controller's view:
//!
//! * `y_p` is the plant's true output (`plant-trace.csv`, every 1 ms);
//! * `y_r` is this file's own integration of the reference model `ẋ_r = A_r x_r + B_r r(t)`
//!   (RK4 at 0.1 ms) for the `r(t)` the run defines (a sine's continuation, else the
//!   zero-order hold of `r(k)`, as `ncs_control::hinf::feedback` reads the reference);
//! * `w` is what the plant was really pushed by: `u_applied − u_cmd` of the plant trace, divided
//!   by `β` where `B_w = β B` (the paper's `B_w = [0 b_w]ᵀ` is an input disturbance).
//!
//! The networks are the certificate's (`τ_k ∈ [τ1, τ_max] = [5, 15]` ms, at most `d = 2`
//! consecutive drops, so `τ(t) ∈ [τ1, 3h + τ_max] = [5, 60]` ms), on two actuators:
//!
//! * **On tick** (`apply` unset). The actuator applies at `epoch + k h`, so a sample whose
//!   control reaches it within the period is applied exactly `h = τ_max` after it was taken:
//!   every delivered packet is delayed by the certificate's largest network delay, and `τ(t)`
//!   only takes the values the tick grid allows. The downlink drops plans in the paper's
//!   pattern `011011…`, so `τ(t)` sweeps the whole sawtooth up to `3h + τ_max = τ2`. Another
//!   scenario jitters the uplink so that some samples miss their tick (`τ_k = 2h`) and drops
//!   every other plan, the other extreme of the same interval.
//! * **On arrival** (`apply = "on-arrival"`, the paper's own model, §1: Assumption 2 and `τ(t)`):
//!   the newest plan's input acts when its packet arrives, so `τ_k` is whatever the network makes
//!   it. The controller ticks 0.5 ms after the sample (the 0.2 ms uplink is in before it), the
//!   downlink delays are not multiples of `h` — uniform on [4.5, 15) ms, a deterministic sawtooth
//!   4.5, 5.5, …, 14.5 ms over the delivered plans, and uniform on [14, 15) ms at the top of the
//!   network interval (the certificate's worst case) — and the downlink drops `011011…`, so `τ(t)`
//!   sweeps continuously from `τ1` up to `3h + τ_k ≤ τ2`. An input acts on the plant from the start
//!   of the 1 ms physics step its DAQ write (arrival + 20 µs) falls in (the grid plant's rule),
//!   which is `τ_k` = 5–15 ms after its sample: a packet arriving up to 0.5 ms after `τ_max` still
//!   drives the plant from `τ_max`, and the delays are measured from that instant, the one the
//!   plant ran with.
//!
//! The delays each run really produced are recovered from the traces and must lie in
//! `[τ1, τ2]`; a run outside the certified set would prove nothing. On tick
//! ([`on_tick_delays`]): the sample behind the plan applied at each tick. On arrival
//! ([`on_arrival_delays`]): the sample behind each applied input (`actuator-arrivals.csv`'s
//! `computed_at` → the controller trace's `measured_k`), the instant it took effect, checked
//! against the plant's input on every 1 ms step, and `τ(t) = t − i_k h` between arrivals.
//!
//! Inputs: sines in `r` at several frequencies, a step and a square wave; for the cases with
//! `B_w ≠ 0`, sines, a chirp and seeded noise in `w`, and the paper's own `w = 0.1 sin 5t`,
//! `r = 5 sin t`. Cases 2 and 3 run with the paper's time-varying `F(t) = 0.98 cos t` and with
//! the constant extremes `F = ±1` of the norm-bounded uncertainty (on arrival: `F(t)` and
//! `F = −1`, the worse extreme on tick). Measured, the on-arrival rows give the on-tick
//! ratios to within 0.0002 (worst 0.73 γ, 0.58 γ and 0.64 γ for cases 1–3 on either
//! actuator): at these frequencies the ratio follows the held input's age, which both
//! actuators sweep up to `τ2`.
//!
//! `cargo test -p ncs-testbed --test hinf_l2_gain -- --nocapture` prints the table.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::fmt::Write as _;
use std::path::Path;

use ncs_control::hinf::HinfGains;
use ncs_experiment::Experiment;
use ncs_testbed::engine;

use support::Csv;
use support::out_dir;

/// The paper's motor gain `b0` (rad/(V s²)).
const B0: f64 = 36.96;
/// The run's period, s.
const H: f64 = 0.015;
/// `H` in whole milliseconds, for the file's durations.
const H_MS: i64 = 15;
/// The plant trace's step, s.
const STEP: f64 = 0.001;

/// One of the paper's Example 1 cases.
struct Case {
    name: &'static str,
    file: &'static str,
    /// `b_w` of `B_w = [0 b_w]ᵀ`.
    b_w: f64,
    /// The uncertainty level `i` (5 i %) the robust γ covers; `None`: nominal.
    level: Option<f64>,
}

const CASES: [Case; 3] = [
    Case {
        name: "case 1 (nominal, B_w = 0)",
        file: "hinf-example1-case1.toml",
        b_w: 0.0,
        level: None,
    },
    Case {
        name: "case 2 (15 %, B_w = [0 10])",
        file: "hinf-example1-case2.toml",
        b_w: 10.0,
        level: Some(3.0),
    },
    Case {
        name: "case 3 (20 %, B_w = [0 36.96])",
        file: "hinf-example1-case3.toml",
        b_w: 36.96,
        level: Some(4.0),
    },
];

/// The reference-model input `r`.
#[derive(Clone, Copy, Debug)]
enum Reference {
    Zero,
    /// `amplitude · sin(ω t)`.
    Sine {
        amplitude: f64,
        omega: f64,
    },
    /// 0, then `after` from `at_s` (a whole number of periods).
    Step {
        at_s: f64,
        after: f64,
    },
    /// `±amplitude`, `+` for the first half of each period.
    Square {
        amplitude: f64,
        period_s: f64,
    },
}

impl Reference {
    fn toml(self) -> String {
        match self {
            Reference::Zero => "kind = \"constant\"\nvalue = 0.0\n".into(),
            Reference::Sine { amplitude, omega } => format!(
                "kind = \"sine\"\namplitude = {amplitude:?}\nperiod = \"{:?}s\"\n",
                std::f64::consts::TAU / omega
            ),
            Reference::Step { at_s, after } => {
                format!(
                    "kind = \"step\"\nat = \"{}ms\"\nafter = {after:?}\n",
                    (at_s / H).round() as i64 * H_MS
                )
            }
            Reference::Square {
                amplitude,
                period_s,
            } => format!(
                "kind = \"square\"\namplitude = {amplitude:?}\nperiod = \"{}ms\"\n",
                (period_s / H).round() as i64 * H_MS
            ),
        }
    }

    /// `r(t)` as the hinf strategy's reference model reads it: a sine continuously, every
    /// other kind as the zero-order hold of its value at the steps.
    fn at(self, t: f64) -> f64 {
        let k = (t / H + 1e-9).floor();
        match self {
            Reference::Zero => 0.0,
            Reference::Sine { amplitude, omega } => amplitude * (omega * t).sin(),
            Reference::Step { at_s, after } => {
                if k >= (at_s / H).round() {
                    after
                } else {
                    0.0
                }
            }
            Reference::Square {
                amplitude,
                period_s,
            } => {
                let period = (period_s / H).round();
                if k.rem_euclid(period) < period / 2.0 {
                    amplitude
                } else {
                    -amplitude
                }
            }
        }
    }
}

/// The disturbance `w` (entering through `B_w`).
#[derive(Clone, Copy, Debug)]
enum Disturbance {
    None,
    /// `amplitude · sin(ω t)`.
    Sine {
        amplitude: f64,
        omega: f64,
    },
    /// A sweep from `from` to `to` rad/s over the whole run.
    Chirp {
        amplitude: f64,
        from: f64,
        to: f64,
    },
    /// Seeded uniform noise held for `hold_s`.
    Noise {
        amplitude: f64,
        hold_s: f64,
    },
}

impl Disturbance {
    /// The `[[plant.disturbances]]` entry, as an input disturbance of `β w`.
    fn toml(self, beta: f64, duration_s: f64) -> String {
        let table = match self {
            Disturbance::None => return String::new(),
            Disturbance::Sine { amplitude, omega } => format!(
                "kind = \"sine\"\namplitude = {:?}\nangular-frequency = \"{omega:?}rad/s\"\n",
                amplitude * beta
            ),
            Disturbance::Chirp {
                amplitude,
                from,
                to,
            } => format!(
                "kind = \"chirp\"\namplitude = {:?}\nfrom-angular-frequency = \"{from:?}rad/s\"\n\
                 to-angular-frequency = \"{to:?}rad/s\"\nduration = \"{duration_s:?}s\"\n",
                amplitude * beta
            ),
            Disturbance::Noise { amplitude, hold_s } => format!(
                "kind = \"noise\"\namplitude = {:?}\nhold = \"{hold_s:?}s\"\nseed = 17\n",
                amplitude * beta
            ),
        };
        format!("[[plant.disturbances]]\ninput = 0\n{table}")
    }
}

/// The norm-bounded `F` the plant runs with.
#[derive(Clone, Copy, Debug)]
enum Perturbation {
    /// The paper's `F(t) = [0 0; 0 0.98 cos t]`.
    Paper,
    /// The constant `F = [0 0; 0 f]`.
    Constant(f64),
}

impl Perturbation {
    /// The `[plant.uncertainty.norm-bounded]` table's keys at level `i`.
    fn body(self, level: f64) -> String {
        let (amplitude, omega) = match self {
            Perturbation::Paper => (0.98, 1.0),
            Perturbation::Constant(f) => (f, 0.0),
        };
        format!(
            "g = [[0.0, 0.0], [0.0, 1.9]]\ne-a = [[0.0, 0.0], [0.0, {:?}]]\n\
             e-b = [[0.0], [{level:?}]]\nf = [[0.0, 0.0], [0.0, {amplitude:?}]]\n\
             angular-frequency = \"{omega:?}rad/s\"\n",
            0.65 * level
        )
    }

    fn toml(self, level: f64) -> String {
        format!("[plant.uncertainty.norm-bounded]\n{}", self.body(level))
    }

    fn label(self) -> String {
        match self {
            Perturbation::Paper => "F = 0.98 cos t".into(),
            Perturbation::Constant(f) => format!("F = {f:+}"),
        }
    }
}

/// How the network treats the loop, and which actuator meets it.
#[derive(Clone, Copy, Debug)]
enum Network {
    /// Time-triggered actuator. Constant 7 ms each way (a sample's control reaches the
    /// actuator within the period: `τ_k = h`), plans dropped `011011…`: `τ(t)` sweeps
    /// `[h, 4h)`.
    Sawtooth,
    /// Time-triggered actuator. Uplink 0.5–14.5 ms uniform (samples later than the
    /// controller's tick wait one period: `τ_k ∈ {h, 2h}`), plans dropped `0101…`: `τ(t)` up
    /// to `4h`.
    Jittered,
    /// On-arrival actuator (the paper's event-driven hold). Uplink 0.2 ms, controller tick
    /// 0.5 ms after the sample, downlink uniform on [4.5, 15) ms, plans dropped `011011…`:
    /// each delivered input acts 5–15 ms after its sample and `τ(t)` sweeps `[τ1, τ2]`.
    ArrivalUniform,
    /// On-arrival actuator, the downlink delay a deterministic sawtooth over the delivered
    /// plans (4.5, 5.5, …, 14.5 ms, repeated), plans dropped `011011…`: every input delay
    /// 5, 6, …, 15 ms in turn.
    ArrivalSawtooth,
    /// On-arrival actuator, the downlink delay uniform on [14, 15) ms, the top of the
    /// certificate's network delay (its worst case), plans dropped `011011…`: inputs act 14 or
    /// 15 ms after their sample and `τ(t)` reaches `3h + τ_max = τ2`.
    ArrivalTop,
}

/// The on-arrival networks' uplink and controller timing: every sample is in before the
/// controller's tick, so the whole delay is the downlink's.
const ARRIVAL_UPLINK: &str = "[network.uplink.profile.delay]\nbase = \"200us\"\n";
/// The paper's drop pattern on the downlink (`d = 2`).
const DROP_011: &str = "[network.downlink.profile.loss]\nmodel = \"pattern\"\npattern = \"011\"\n";

impl Network {
    fn toml(self) -> String {
        match self {
            Network::Sawtooth => format!(
                "[network.uplink.profile.delay]\nbase = \"7ms\"\n\
                 [network.downlink.profile.delay]\nbase = \"7ms\"\n{DROP_011}"
            ),
            Network::Jittered => "[network.uplink.profile.delay]\nbase = \"7.5ms\"\n\
                 jitter = \"7ms\"\npreserve-order = true\n\
                 [network.downlink.profile.delay]\nbase = \"7ms\"\n\
                 [network.downlink.profile.loss]\nmodel = \"pattern\"\npattern = \"01\"\n"
                .into(),
            Network::ArrivalUniform => format!(
                "{ARRIVAL_UPLINK}[network.downlink.profile.delay]\nbase = \"9.75ms\"\n\
                 jitter = \"5.25ms\"\ndistribution = \"uniform\"\n{DROP_011}"
            ),
            Network::ArrivalSawtooth => {
                let samples: Vec<String> = (0..11)
                    .map(|i| format!("\"{}us\"", 4500 + 1000 * i))
                    .collect();
                format!(
                    "{ARRIVAL_UPLINK}[network.downlink.profile.delay.trace]\n\
                     samples = [{}]\nat-end = \"loop\"\n{DROP_011}",
                    samples.join(", ")
                )
            }
            Network::ArrivalTop => format!(
                "{ARRIVAL_UPLINK}[network.downlink.profile.delay]\nbase = \"14.5ms\"\n\
                 jitter = \"0.5ms\"\ndistribution = \"uniform\"\n{DROP_011}"
            ),
        }
    }

    /// Whether the actuator applies on arrival (`apply = "on-arrival"`) rather than at its
    /// ticks (the default `"on-tick"`).
    fn on_arrival(self) -> bool {
        matches!(
            self,
            Network::ArrivalUniform | Network::ArrivalSawtooth | Network::ArrivalTop
        )
    }

    /// The `[actuator]` keys and the controller's tick offset (µs after the sample) the
    /// network is built for.
    fn actuator_toml(self) -> &'static str {
        if self.on_arrival() {
            "apply = \"on-arrival\"\n"
        } else {
            ""
        }
    }

    fn tick_offset_us(self) -> u64 {
        if self.on_arrival() { 500 } else { 7500 }
    }

    fn label(self) -> &'static str {
        match self {
            Network::Sawtooth => "011, tau_k = h",
            Network::Jittered => "01, tau_k in {h, 2h}",
            Network::ArrivalUniform => "011, downlink U[4.5, 15) ms",
            Network::ArrivalSawtooth => "011, downlink sawtooth 4.5..14.5 ms",
            Network::ArrivalTop => "011, downlink U[14, 15) ms",
        }
    }

    fn actuator_label(self) -> &'static str {
        if self.on_arrival() {
            "on-arrival"
        } else {
            "on-tick"
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Scenario {
    reference: Reference,
    disturbance: Disturbance,
    perturbation: Perturbation,
    network: Network,
    duration_s: f64,
}

impl Scenario {
    fn label(&self) -> String {
        let r = match self.reference {
            Reference::Zero => "r = 0".to_owned(),
            Reference::Sine { amplitude, omega } => format!("r = {amplitude} sin {omega}t"),
            Reference::Step { after, .. } => format!("r = {after} step"),
            Reference::Square {
                amplitude,
                period_s,
            } => {
                format!("r = {amplitude} square {period_s} s")
            }
        };
        let w = match self.disturbance {
            Disturbance::None => String::new(),
            Disturbance::Sine { amplitude, omega } => format!(", w = {amplitude} sin {omega}t"),
            Disturbance::Chirp {
                amplitude,
                from,
                to,
            } => {
                format!(", w = {amplitude} chirp {from}-{to} rad/s")
            }
            Disturbance::Noise { amplitude, hold_s } => {
                format!(", w = noise ±{amplitude} / {} ms", hold_s * 1e3)
            }
        };
        format!("{r}{w}")
    }
}

/// The scenarios run for `case`.
fn scenarios(case: &Case) -> Vec<Scenario> {
    let base = Scenario {
        reference: Reference::Zero,
        disturbance: Disturbance::None,
        perturbation: Perturbation::Paper,
        network: Network::Sawtooth,
        duration_s: 4.0,
    };
    let sine = |omega| Reference::Sine {
        amplitude: 1.0,
        omega,
    };
    let mut list = vec![
        Scenario {
            reference: sine(1.0),
            ..base
        },
        Scenario {
            reference: sine(5.0),
            ..base
        },
        Scenario {
            reference: sine(5.0),
            network: Network::Jittered,
            ..base
        },
        Scenario {
            reference: sine(10.0),
            ..base
        },
        Scenario {
            reference: sine(20.0),
            ..base
        },
        Scenario {
            reference: Reference::Step {
                at_s: 0.3,
                after: 1.0,
            },
            ..base
        },
        Scenario {
            reference: Reference::Square {
                amplitude: 1.0,
                period_s: 0.6,
            },
            ..base
        },
    ];
    // The paper's own actuator (on arrival), with input delays spread over the certificate's
    // network interval and at its top.
    for network in [
        Network::ArrivalUniform,
        Network::ArrivalSawtooth,
        Network::ArrivalTop,
    ] {
        list.push(Scenario {
            reference: sine(5.0),
            network,
            ..base
        });
    }
    if case.b_w != 0.0 {
        let w = |disturbance| Scenario {
            disturbance,
            ..base
        };
        list.extend([
            // The paper's own inputs (paper §4, Example 1).
            Scenario {
                reference: Reference::Sine {
                    amplitude: 5.0,
                    omega: 1.0,
                },
                disturbance: Disturbance::Sine {
                    amplitude: 0.1,
                    omega: 5.0,
                },
                ..base
            },
            w(Disturbance::Sine {
                amplitude: 1.0,
                omega: 5.0,
            }),
            w(Disturbance::Sine {
                amplitude: 1.0,
                omega: 25.0,
            }),
            w(Disturbance::Chirp {
                amplitude: 1.0,
                from: 1.0,
                to: 60.0,
            }),
            w(Disturbance::Noise {
                amplitude: 1.0,
                hold_s: 0.015,
            }),
            Scenario {
                perturbation: Perturbation::Constant(1.0),
                ..w(Disturbance::Sine {
                    amplitude: 1.0,
                    omega: 5.0,
                })
            },
            Scenario {
                perturbation: Perturbation::Constant(-1.0),
                ..w(Disturbance::Sine {
                    amplitude: 1.0,
                    omega: 5.0,
                })
            },
        ]);
        // On arrival: the configs' own inputs on the spread delays, and the disturbance at
        // the top delays under the paper's F(t) and the worse constant extreme.
        let sine_w = Disturbance::Sine {
            amplitude: 1.0,
            omega: 5.0,
        };
        list.extend([
            Scenario {
                reference: Reference::Sine {
                    amplitude: 5.0,
                    omega: 1.0,
                },
                disturbance: Disturbance::Sine {
                    amplitude: 0.1,
                    omega: 5.0,
                },
                network: Network::ArrivalUniform,
                ..base
            },
            Scenario {
                network: Network::ArrivalTop,
                ..w(sine_w)
            },
            Scenario {
                network: Network::ArrivalTop,
                perturbation: Perturbation::Constant(-1.0),
                ..w(sine_w)
            },
        ]);
    }
    list
}

/// The `[controller.hinf]` section of a case's config, read through the experiment loader
/// (which resolves the gains file), as a TOML table to embed in a scenario's experiment.
fn case_experiment(case: &Case) -> Experiment {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("configs")
        .join(case.file);
    Experiment::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A matrix given as rows.
type Rows = Vec<Vec<f64>>;

fn mat_vec(m: &Rows, x: &[f64]) -> Vec<f64> {
    m.iter()
        .map(|row| row.iter().zip(x).map(|(a, b)| a * b).sum())
        .collect()
}

fn rows_toml(m: &Rows) -> String {
    let rows: Vec<String> = m
        .iter()
        .map(|r| {
            let v: Vec<String> = r.iter().map(|x| format!("{x:?}")).collect();
            format!("[{}]", v.join(", "))
        })
        .collect();
    format!("[{}]", rows.join(", "))
}

/// The experiment of `scenario` for `case`: the case's hinf section (gains and models) in a
/// loop that meets the paper's assumptions exactly (full state sensed without noise or filter,
/// no saturation, the certificate's network).
fn scenario_experiment(case: &Case, base: &Experiment, scenario: &Scenario) -> Experiment {
    let hinf = &base.controller.hinf;
    let n_p = hinf.plant.a.len();
    let identity: Rows = (0..n_p)
        .map(|i| (0..n_p).map(|j| f64::from(u8::from(i == j))).collect())
        .collect();
    let beta = case.b_w / B0;
    let mut text = String::new();
    let _ = write!(
        text,
        "[run]\nname = \"hinf-l2\"\nduration = \"{}s\"\nperiod = \"15ms\"\nseed = 9\n\n\
         [plant.model]\nkind = \"state-space\"\na = {}\nb = {}\nc = {}\n\n",
        scenario.duration_s,
        rows_toml(&hinf.plant.a),
        rows_toml(&hinf.plant.b),
        rows_toml(&identity),
    );
    if let Some(level) = case.level {
        text.push_str(&scenario.perturbation.toml(level));
    }
    text.push_str(&scenario.disturbance.toml(beta, scenario.duration_s));
    let _ = write!(
        text,
        "\n[sensor]\nchannels = {n_p}\nperiod = \"15ms\"\nsample-rate = \"200Hz\"\n\
         [sensor.filter]\nkind = \"none\"\n\n\
         [actuator]\ninputs = 1\nfallback = \"hold\"\nwatchdog = \"1s\"\n{}\n\
         [controller]\nstrategy = \"hinf\"\ntick-offset = \"{}us\"\ninput-limit = [1000.0]\n\
         [controller.reference]\n{}\n{}",
        scenario.network.actuator_toml(),
        scenario.network.tick_offset_us(),
        scenario.reference.toml(),
        scenario.network.toml()
    );
    let mut doc: toml::Table = toml::from_str(&text).unwrap();
    let section = toml::Table::try_from(hinf).unwrap();
    let controller = doc
        .get_mut("controller")
        .and_then(toml::Value::as_table_mut)
        .unwrap();
    controller.insert("hinf".into(), toml::Value::Table(section));
    let text = toml::to_string(&doc).unwrap();
    Experiment::from_toml_str(&text, format!("{} scenario", case.file))
        .unwrap_or_else(|e| panic!("{text}\n{e}"))
}

/// What one run achieved.
#[derive(Debug, Clone, Copy)]
struct Measured {
    /// `‖e‖₂`.
    e_l2: f64,
    /// `‖w‖₂`.
    w_l2: f64,
    /// `‖r‖₂`.
    r_l2: f64,
    /// `‖y_r‖₂`.
    yr_l2: f64,
    /// `‖y_p‖₂`.
    yp_l2: f64,
    /// Smallest and largest `τ(t)` of the run, s.
    tau_min: f64,
    tau_max: f64,
}

impl Measured {
    fn gain(&self) -> f64 {
        self.e_l2 / (self.w_l2 * self.w_l2 + self.r_l2 * self.r_l2).sqrt()
    }
}

/// `y_r(t)` every `STEP` over `[0, T]` (from `x_r(0) = 0`) and `∫ r²`, by RK4 at `STEP / 10`.
fn reference_output(
    a: &Rows,
    b: &Rows,
    c: &Rows,
    r: impl Fn(f64) -> f64,
    samples: usize,
) -> (Vec<f64>, f64) {
    let n = a.len();
    let sub = 10;
    let dt = STEP / sub as f64;
    let rhs = |x: &[f64], r: f64| -> Vec<f64> {
        let ax = mat_vec(a, x);
        let br = mat_vec(b, &[r]);
        ax.iter().zip(&br).map(|(p, q)| p + q).collect()
    };
    let mut x = vec![0.0; n];
    let mut y = Vec::with_capacity(samples + 1);
    y.push(mat_vec(c, &x)[0]);
    let mut r2 = 0.0;
    for k in 0..samples {
        for s in 0..sub {
            let t = (k * sub + s) as f64 * dt;
            // r is held within each of these sub-steps' halves exactly when it is piecewise
            // constant on the period grid (which the sub-step grid refines).
            let (r0, rm, r1) = (r(t), r(t + dt / 2.0), r(t + dt * (1.0 - 1e-6)));
            r2 += (r0 * r0 + 4.0 * rm * rm + r1 * r1) / 6.0 * dt;
            let step = |x: &[f64], k: &[f64], f: f64| -> Vec<f64> {
                x.iter().zip(k).map(|(a, b)| a + b * f).collect()
            };
            let k1 = rhs(&x, r0);
            let k2 = rhs(&step(&x, &k1, dt / 2.0), rm);
            let k3 = rhs(&step(&x, &k2, dt / 2.0), rm);
            let k4 = rhs(&step(&x, &k3, dt), r1);
            for i in 0..n {
                x[i] += (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) * dt / 6.0;
            }
        }
        y.push(mat_vec(c, &x)[0]);
    }
    (y, r2)
}

/// `τ(t)` of a run on the time-triggered actuator, as `(min, sup)` in s: the sample behind the
/// input applied at each actuator tick, whose write holds over that tick's period. The actuator
/// applies the newest plan delivered before its tick (the plans, stamped `k`, arrive after slot
/// `k` and are applied by the hold rule, whose trace rows name no plan), so the plan is found
/// from the network's ground truth and checked against what was applied.
fn on_tick_delays(dir: &Path, experiment: &Experiment, summary: &engine::RunSummary) -> (f64, f64) {
    let period_ns = summary.period_ns;
    let offset_ns = experiment.controller.tick_offset().as_nanos();
    let network = Csv::read(&dir.join("network-trace.csv"));
    let mut delivered: Vec<(i64, u64)> = network
        .text("direction")
        .iter()
        .zip(network.column("sent_ns"))
        .zip(network.column("delivered_ns"))
        .filter(|((d, _), _)| d.as_str() == "downlink")
        .filter_map(|((_, sent), at)| {
            let tick = ((sent? - (summary.epoch_ns + offset_ns) as f64) / period_ns as f64).round();
            Some((at? as i64, tick as u64))
        })
        .collect();
    delivered.sort_unstable();
    let controller = ControllerTicks::read(dir);
    let actuator = Csv::read(&dir.join("actuator-trace.csv"));
    let (mut tau_min, mut tau_max) = (f64::INFINITY, 0.0f64);
    let mut next = 0;
    let mut newest: Option<u64> = None;
    for (j, u) in actuator.column("k").iter().zip(actuator.column("u0")) {
        let (Some(j), Some(u)) = (j, u) else {
            continue;
        };
        let tick_at = summary.epoch_ns + *j as i64 * period_ns;
        while next < delivered.len() && delivered[next].0 < tick_at {
            newest = newest.max(Some(delivered[next].1));
            next += 1;
        }
        // Before the first plan, and from plans computed before the first sample, the input
        // is u = 0: the zero initial history, with no sample behind it.
        let Some(c) = newest else {
            assert_eq!(u, 0.0);
            continue;
        };
        assert_eq!(u, controller.u[&c], "tick {j} applies the plan of tick {c}");
        let Some(&i) = controller.sample.get(&c) else {
            continue;
        };
        tau_min = tau_min.min((j - i) * H);
        tau_max = tau_max.max((j + 1.0 - i) * H);
    }
    (tau_min, tau_max)
}

/// The controller's ticks: the sample each one used (`measured_k`, absent before the first
/// sample) and the input it sent.
struct ControllerTicks {
    sample: std::collections::BTreeMap<u64, f64>,
    u: std::collections::BTreeMap<u64, f64>,
}

impl ControllerTicks {
    fn read(dir: &Path) -> ControllerTicks {
        let controller = Csv::read(&dir.join("controller-trace.csv"));
        let by_tick = |name: &str| -> std::collections::BTreeMap<u64, f64> {
            controller
                .column("k")
                .iter()
                .zip(controller.column(name))
                .filter_map(|(k, v)| Some((k.map(|k| k as u64)?, v?)))
                .collect()
        };
        ControllerTicks {
            sample: by_tick("measured_k"),
            u: by_tick("u0"),
        }
    }
}

/// `τ(t) = t − i_k h` of a run on the on-arrival actuator, as `(min, sup)` in s over
/// `[0, duration]`, recovered from the run's traces.
///
/// With `apply = "on-arrival"` the plant's input changes only when a plan that is the newest
/// so far arrives: each row of `actuator-arrivals.csv` is one, and nothing else moves it (the
/// ticks hold, `fallback = "hold"`, and a single-input plan has no slot left to fill by its
/// arrival). For each row:
///
/// * the sample behind the input is the controller trace's `measured_k` of the plan's tick
///   (`computed_at`), the paper's `i_k`; the row's `u0` must be that tick's `u0`;
/// * the input acts on the plant from the start of the 1 ms physics step in which its DAQ
///   write falls (`arrived_at_ns` + half of `daq_write_ns`, the round trip's midpoint): the
///   grid plant applies a write over the step that starts at `floor(t)`
///   (`ncs_shell::plant::GridPlant`). That is the `i_k h + τ_k` the plant really ran with;
///   the plant trace's `u_cmd0` is checked against it on every step of the run, so the
///   recovered piecewise-constant input is exactly the plant's.
///
/// Between two such instants `s_j < s_{j+1}` the input of sample `i_j` is held, so `τ(t)`
/// rises with slope 1 from `s_j − i_j h` (its smallest value, right after the arrival) to
/// just below `s_{j+1} − i_j h` (its supremum, just before the next arrival that applies a
/// newer input); the last one is held to the end of the run. A newer plan on the same sample
/// (no fresh sample in between) continues the same ramp, and the sample index never
/// decreases (asserted). Before the first input with a sample behind it (`u = 0`) the loop
/// runs on its zero initial history and `τ(t)` is not defined.
fn on_arrival_delays(dir: &Path, summary: &engine::RunSummary, samples: usize) -> (f64, f64) {
    let controller = ControllerTicks::read(dir);
    let arrivals = Csv::read(&dir.join("actuator-arrivals.csv"));
    let step_ns = (STEP * 1e9).round() as i64;
    // (plant step the input acts from, its sample if any, its value), in arrival order.
    let mut applied: Vec<(usize, Option<f64>, f64)> = Vec::new();
    for (((at, write), tick), u) in arrivals
        .column("arrived_at_ns")
        .iter()
        .zip(arrivals.column("daq_write_ns"))
        .zip(arrivals.column("computed_at"))
        .zip(arrivals.column("u0"))
    {
        let (at, write, tick, u) = (
            at.unwrap(),
            write.unwrap(),
            tick.unwrap() as u64,
            u.unwrap(),
        );
        assert_eq!(
            u, controller.u[&tick],
            "the arrival applies the plan of tick {tick}"
        );
        let written_ns = at as i64 + write as i64 / 2 - summary.epoch_ns;
        let step = usize::try_from(written_ns.div_euclid(step_ns)).unwrap();
        // Several writes within one step: the last one wins (the grid plant's rule).
        if applied.last().is_some_and(|(s, _, _)| *s == step) {
            applied.pop();
        }
        applied.push((step, controller.sample.get(&tick).copied(), u));
    }
    // The plant ran exactly this input: row `k` of the plant trace is the step
    // `[(k − 1) ms, k ms)`.
    let plant = Csv::read(&dir.join("plant-trace.csv"));
    let mut current = 0;
    for (k, u) in plant.column("k").iter().zip(plant.column("u_cmd0")) {
        let Some(k) = k.map(|k| k as usize).filter(|k| (1..=samples).contains(k)) else {
            continue;
        };
        while current < applied.len() && applied[current].0 < k {
            current += 1;
        }
        let expected = current.checked_sub(1).map_or(0.0, |j| applied[j].2);
        assert_eq!(u.unwrap(), expected, "plant step {} ms", k - 1);
    }
    let (mut tau_min, mut tau_max) = (f64::INFINITY, 0.0f64);
    let mut last_sample = f64::NEG_INFINITY;
    for (j, &(from, sample, u)) in applied.iter().enumerate() {
        let Some(i) = sample else {
            assert!(
                last_sample.is_infinite(),
                "an input without a sample after one with"
            );
            assert_eq!(u, 0.0, "before the first sample the input is zero");
            continue;
        };
        assert!(
            i >= last_sample,
            "the held sample went back from {last_sample} to {i}"
        );
        last_sample = i;
        let until = applied.get(j + 1).map_or(samples, |next| next.0);
        tau_min = tau_min.min(from as f64 * STEP - i * H);
        tau_max = tau_max.max(until as f64 * STEP - i * H);
    }
    (tau_min, tau_max)
}

/// Runs `scenario` and measures it from the run directory.
fn measure(case: &Case, base: &Experiment, scenario: &Scenario, dir: &Path) -> Measured {
    let experiment = scenario_experiment(case, base, scenario);
    let summary = engine::run(&experiment, dir).unwrap();
    assert_eq!(summary.controller_silent_ticks, 0, "{}", scenario.label());
    let hinf = &base.controller.hinf;
    let reference = &hinf.reference_model;

    // y_p = C_p x_p on the plant's 1 ms grid, x_p(0) = 0.
    let plant = Csv::read(&dir.join("plant-trace.csv"));
    let n_p = hinf.plant.a.len();
    let states: Vec<Vec<Option<f64>>> = (0..n_p)
        .map(|i| plant.column(&format!("y_true{i}")))
        .collect();
    let k = plant.column("k");
    let samples = (scenario.duration_s / STEP).round() as usize;
    let mut y_p = vec![0.0; samples + 1];
    let mut seen = vec![false; samples + 1];
    for (row, k) in k.iter().enumerate() {
        let Some(k) = k.map(|k| k as usize).filter(|k| *k <= samples) else {
            continue;
        };
        let x: Vec<f64> = states.iter().map(|c| c[row].unwrap()).collect();
        y_p[k] = mat_vec(&hinf.plant.c, &x)[0];
        seen[k] = true;
    }
    assert!(
        seen[1..].iter().all(|s| *s),
        "the plant trace must cover every millisecond"
    );

    let (y_r, r2) = reference_output(
        &reference.a,
        &reference.b,
        &reference.c,
        |t| scenario.reference.at(t),
        samples,
    );
    let e: Vec<f64> = y_p.iter().zip(&y_r).map(|(p, r)| p - r).collect();
    let trapezoid = |v: &[f64]| -> f64 {
        v.windows(2)
            .map(|w| (w[0] * w[0] + w[1] * w[1]) / 2.0 * STEP)
            .sum()
    };

    // w: what the plant was pushed by, per step (held over it), divided by β.
    let beta = case.b_w / B0;
    let cmd = plant.column("u_cmd0");
    let applied = plant.column("u_applied0");
    let mut w2 = 0.0;
    for ((row, c), a) in k.iter().zip(&cmd).zip(&applied) {
        if row.is_some_and(|k| k as usize <= samples) {
            let d = a.unwrap() - c.unwrap();
            if beta == 0.0 {
                assert_eq!(d, 0.0, "no disturbance when B_w = 0");
            } else {
                w2 += (d / beta).powi(2) * STEP;
            }
        }
    }

    let (tau_min, tau_max) = if scenario.network.on_arrival() {
        on_arrival_delays(dir, &summary, samples)
    } else {
        on_tick_delays(dir, &experiment, &summary)
    };
    Measured {
        e_l2: trapezoid(&e).sqrt(),
        w_l2: w2.sqrt(),
        r_l2: r2.sqrt(),
        yr_l2: trapezoid(&y_r).sqrt(),
        yp_l2: trapezoid(&y_p).sqrt(),
        tau_min,
        tau_max,
    }
}

/// Theorem 1's certified γ for the gain the case runs, from the case file's `[hinf]` design
/// problem (plant, reference model, delay interval, uncertainty).
#[cfg(feature = "sdp")]
fn recomputed_gamma(name: &str, base: &Experiment, gains: &HinfGains) -> f64 {
    use ncs_design::hinf::analysis::{AnalysisOptions, Certificate, guaranteed_gamma};
    use ncs_design::hinf::model::AugmentedModel;
    let design = base
        .hinf
        .as_ref()
        .unwrap_or_else(|| panic!("{name}: the case file has no [hinf] design problem"));
    let model = AugmentedModel::from_config(design).unwrap();
    let rows: Vec<Vec<f64>> = gains
        .k1
        .iter()
        .zip(&gains.k2)
        .map(|(a, b)| a.iter().chain(b).copied().collect())
        .collect();
    let k = nalgebra::DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j]);
    let result = guaranteed_gamma(&model, &k, &AnalysisOptions::default());
    assert_eq!(
        result.certificate,
        Certificate::Certified,
        "{name}: {result:?}"
    );
    let gamma = result.gamma.unwrap();
    assert!(
        (gamma - gains.gamma).abs() <= 0.02 * gamma,
        "{name}: the gains file says gamma {} but Theorem 1 certifies {gamma}",
        gains.gamma
    );
    gamma
}

/// Without the SDP solver (the `sdp` feature) Theorem 1 cannot be re-run: the γ is the gains
/// file's, as `ncs design hinf` certified it. `.ci/run` runs this test with the feature too.
#[cfg(not(feature = "sdp"))]
fn recomputed_gamma(_name: &str, _base: &Experiment, gains: &HinfGains) -> f64 {
    gains.gamma
}

#[test]
fn the_achieved_l2_gain_stays_below_the_certified_gamma() {
    let mut table = String::from(
        "| case | actuator | network | uncertainty | inputs | tau range (ms) | ||e||2 / ||w; r||2 | gamma (Theorem 1) | ratio / gamma |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    let mut failures = Vec::new();
    for (c, case) in CASES.iter().enumerate() {
        let base = case_experiment(case);
        let mut gains = base.controller.hinf.resolved_gains().unwrap().clone();
        // The γ to beat is recomputed here by Theorem 1 from the file's own design problem
        // and the gain the strategy runs, not read from the gains file (which could be
        // edited): the file's γ must agree with it, and the recomputed one is used.
        gains.gamma = recomputed_gamma(case.name, &base, &gains);
        // The certificate must cover the uncertainty the plant runs with.
        assert_eq!(gains.robust, case.level.is_some(), "{}", case.name);
        // ... and the B_w it was designed for.
        let design_b_w = base
            .hinf
            .as_ref()
            .and_then(|design| design.plant.b_w.clone())
            .or_else(|| base.controller.hinf.plant.b_w.clone());
        if let Some(b_w) = design_b_w {
            assert!((b_w[1][0] - case.b_w).abs() < 1e-12, "{}: b-w", case.name);
        }
        // The scenarios' perturbation is the case's own (the paper's F(t) at level i).
        if let Some(level) = case.level {
            let own = base.plant.uncertainty.norm_bounded.as_ref().unwrap();
            let mine: plant_sim::NormBoundedConfig =
                toml::from_str(&Perturbation::Paper.body(level)).unwrap();
            let close = |a: &Rows, b: &Rows| {
                a.len() == b.len()
                    && a.iter().zip(b).all(|(x, y)| {
                        x.len() == y.len() && x.iter().zip(y).all(|(p, q)| (p - q).abs() < 1e-9)
                    })
            };
            assert!(close(&own.g, &mine.g), "{}: g", case.name);
            for (name, a, b) in [("e-a", &own.e_a, &mine.e_a), ("e-b", &own.e_b, &mine.e_b)] {
                assert!(
                    close(a.as_ref().unwrap(), b.as_ref().unwrap()),
                    "{}: {name}",
                    case.name
                );
            }
            assert!(close(&own.f, &mine.f), "{}: f", case.name);
            assert_eq!(own.angular_frequency, mine.angular_frequency);
        } else {
            assert!(
                base.plant.uncertainty.norm_bounded.is_none(),
                "{}",
                case.name
            );
        }
        let list = scenarios(case);
        let measured: Vec<Measured> = std::thread::scope(|scope| {
            let handles: Vec<_> = list
                .iter()
                .enumerate()
                .map(|(s, scenario)| {
                    let base = &base;
                    scope.spawn(move || {
                        let dir = out_dir(&format!("ncs-hinf-l2-{c}-{s}"));
                        measure(case, base, scenario, dir.path())
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        for (scenario, m) in list.iter().zip(&measured) {
            let gain = m.gain();
            let _ = writeln!(
                table,
                "| {} | {} | {} | {} | {} | {:.1}-{:.1} | {:.4} | {:.4} | {:.2} |",
                case.name,
                scenario.network.actuator_label(),
                scenario.network.label(),
                if case.level.is_some() {
                    scenario.perturbation.label()
                } else {
                    "none".into()
                },
                scenario.label(),
                m.tau_min * 1e3,
                m.tau_max * 1e3,
                gain,
                gains.gamma,
                gain / gains.gamma
            );
            // The run stayed inside the certified delay set ...
            assert!(
                m.tau_min >= gains.tau1_ms * 1e-3 - 1e-9
                    && m.tau_max <= gains.tau2_ms * 1e-3 + 1e-9,
                "{}, {}: tau in [{}, {}] ms, the certificate covers [{}, {}] ms",
                case.name,
                scenario.label(),
                m.tau_min * 1e3,
                m.tau_max * 1e3,
                gains.tau1_ms,
                gains.tau2_ms
            );
            // ... and the controller drove the plant (a loop that never moved would still
            // give a small ratio at high frequencies).
            assert!(m.yp_l2 > 0.1 * m.yr_l2, "{}: {m:?}", scenario.label());
            if gain >= gains.gamma {
                failures.push(format!(
                    "{}, {}: {gain} >= gamma {}",
                    case.name,
                    scenario.label(),
                    gains.gamma
                ));
            }
        }
        // The scenarios reach the worst-case region, on either actuator: the sawtooth
        // reaches tau2 - h..tau2; on arrival, the input delays also come down to tau1 (within
        // the plant's 1 ms step, at which an arrival takes effect).
        for on_arrival in [false, true] {
            let runs = || {
                list.iter()
                    .zip(&measured)
                    .filter(move |(s, _)| s.network.on_arrival() == on_arrival)
                    .map(|(_, m)| m)
            };
            let reached = runs().map(|m| m.tau_max).fold(0.0, f64::max);
            assert!(
                reached >= gains.tau2_ms * 1e-3 - 1e-9,
                "{} (on arrival: {on_arrival}): the scenarios never reached tau2 ({reached} s)",
                case.name
            );
            if on_arrival {
                let lowest = runs().map(|m| m.tau_min).fold(f64::INFINITY, f64::min);
                assert!(
                    lowest <= gains.tau1_ms * 1e-3 + STEP + 1e-9,
                    "{}: on arrival, the scenarios never came down to tau1 ({lowest} s)",
                    case.name
                );
            }
        }
    }
    println!("{table}");
    assert!(failures.is_empty(), "{}\n{table}", failures.join("\n"));
}

#[test]
fn the_reference_model_integration_matches_its_closed_form() {
    // ẋ_r = −x_r + 5 sin t, y_r = 0.5 x_r from 0: y_r = 1.25 (sin t − cos t + e^{−t}), and
    // ∫ r² over [0, T] = 12.5 (T − sin 2T / 2).
    let r = Reference::Sine {
        amplitude: 5.0,
        omega: 1.0,
    };
    let (y, r2) = reference_output(
        &vec![vec![-1.0]],
        &vec![vec![1.0]],
        &vec![vec![0.5]],
        |t| r.at(t),
        3000,
    );
    for (k, y) in y.iter().enumerate().step_by(250) {
        let t = k as f64 * STEP;
        let exact = 1.25 * (t.sin() - t.cos() + (-t).exp());
        assert!((y - exact).abs() < 1e-10, "t = {t}: {y} vs {exact}");
    }
    assert!(
        (r2 - 12.5 * (3.0 - (6.0f64).sin() / 2.0)).abs() < 1e-9,
        "{r2}"
    );
    // A held reference switches at the period grid: a step at 0.3 s is 0 just before it.
    let step = Reference::Step {
        at_s: 0.3,
        after: 1.0,
    };
    assert_eq!(step.at(0.3 - 1e-7), 0.0);
    assert_eq!(step.at(0.3), 1.0);
    let square = Reference::Square {
        amplitude: 2.0,
        period_s: 0.6,
    };
    assert_eq!(
        (square.at(0.0), square.at(0.31), square.at(0.61)),
        (2.0, -2.0, 2.0)
    );
}
