//! Checks that span a component's section and the shared ones.
//!
//! Component crates check their own sections (`SensorConfig::check`, `ActuatorConfig::check`);
//! this module turns their errors into [`Problem`]s with the dotted key, and adds the checks that
//! need `[run]` too (the sensor's send period must be the run's control period).

use crate::Experiment;
use crate::error::Problem;
use crate::units;

/// The plant when the file has no `[plant]`: the thesis's identified two-axis manipulator.
pub(crate) fn default_plant() -> plant_sim::PlantConfig {
    plant_sim::PlantConfig {
        model: plant_sim::ModelConfig::ThesisArx(plant_sim::ThesisArxConfig::default()),
        uncertainty: Default::default(),
        measurement: Default::default(),
        disturbances: Vec::new(),
    }
}

/// Whether the file sets the dotted `key`.
fn is_set(doc: &toml::Table, key: &str) -> bool {
    let mut parts = key.split('.');
    let Some(first) = parts.next() else {
        return false;
    };
    let mut value = doc.get(first);
    for part in parts {
        value = value.and_then(|v| v.as_table()).and_then(|t| t.get(part));
    }
    value.is_some()
}

/// Fills in what follows the plant where the file does not say it: the sensor reads every
/// plant output (`sensor.channels`), the actuator drives every input (`actuator.inputs`), a
/// PID runs one channel per output of a square plant (`controller.pid.channels`), and the
/// controller's and the PID's input limits are the plant's input ranges (`inf` for an input
/// without one). The thesis's manipulator, the default plant, gives the thesis's values (two
/// axes, 42 mA).
pub(crate) fn follow_plant(exp: &mut Experiment, doc: &toml::Table) {
    let Ok(plant) = plant_sim::SimulatedPlant::new(&exp.plant, exp.run.seed) else {
        return; // reported by check_plant
    };
    let model = plant.model();
    let (outputs, inputs) = (model.n_outputs(), model.n_inputs());
    if !is_set(doc, "sensor.channels") {
        exp.sensor.channels = outputs;
    }
    if !is_set(doc, "actuator.inputs") {
        exp.actuator.inputs = inputs;
    }
    if !is_set(doc, "controller.pid.channels") && outputs == inputs {
        exp.controller.pid.channels = inputs;
    }
    let limits: Vec<f64> = model
        .input_signals()
        .iter()
        .map(|s| {
            s.range
                .map_or(f64::INFINITY, |(lo, hi)| lo.abs().max(hi.abs()))
        })
        .collect();
    let limits = match limits.split_first() {
        Some((first, rest)) if rest.iter().all(|l| l == first) => vec![*first],
        _ => limits,
    };
    if !is_set(doc, "controller.input-limit") && !limits.is_empty() {
        exp.controller.input_limit = limits.clone();
    }
    if !is_set(doc, "controller.pid.gains") {
        use controller_node::PidGains;
        let PidGains::All(one) = &exp.controller.pid.gains else {
            return;
        };
        exp.controller.pid.gains = match &limits[..] {
            [limit] => PidGains::All(ncs_control::pid::PidConfig {
                u_min: -limit,
                u_max: *limit,
                ..one.clone()
            }),
            _ => PidGains::PerChannel(
                limits
                    .iter()
                    .map(|limit| ncs_control::pid::PidConfig {
                        u_min: -limit,
                        u_max: *limit,
                        ..one.clone()
                    })
                    .collect(),
            ),
        };
    }
}

/// A plant section is valid when the plant can be built from it: the model constructors do
/// the checking (dimensions, finiteness, discretisation), so there is one set of rules.
/// The sensor reads every plant output through the DAQ and the actuator writes every plant
/// input, so their channel counts must match the plant's.
pub(crate) fn check_plant(exp: &Experiment, problems: &mut Vec<Problem>) {
    let plant = match plant_sim::SimulatedPlant::new(&exp.plant, exp.run.seed) {
        Ok(plant) => plant,
        Err(e) => {
            problems.push(Problem::new("plant", "a plant that can be built", e));
            return;
        }
    };
    let (outputs, inputs) = (plant.model().n_outputs(), plant.model().n_inputs());
    if exp.sensor.channels != outputs {
        problems.push(Problem::new(
            "sensor.channels",
            format!("the plant's number of outputs ({outputs})"),
            exp.sensor.channels,
        ));
    }
    if exp.actuator.inputs != inputs {
        problems.push(Problem::new(
            "actuator.inputs",
            format!("the plant's number of inputs ({inputs})"),
            exp.actuator.inputs,
        ));
    }
}

pub(crate) fn check_sensor(exp: &Experiment, problems: &mut Vec<Problem>) {
    use sensor_node::config::ConfigError;
    match exp.sensor.check() {
        Ok(()) => {}
        Err(ConfigError::Invalid {
            field,
            value,
            expected,
        }) => problems.push(Problem::new(format!("sensor.{field}"), expected, value)),
        Err(other) => problems.push(Problem::new(
            "sensor.filter",
            "a filter that can be designed",
            other,
        )),
    }
    let run_period_ms = exp.run.period.as_millis_f64();
    if (exp.sensor.period_ms - run_period_ms).abs() > 1e-9 {
        problems.push(Problem::new(
            "sensor.period",
            format!(
                "the run's control period ({}, from run.period)",
                units::format_duration(exp.run.period)
            ),
            format!("\"{}ms\"", exp.sensor.period_ms),
        ));
    }
}

/// The controller checks itself against the run's period (it builds its strategy); the message
/// names the key inside `[controller]`. The law it builds must then fit the loop: read what the
/// sensor sends (the plant's outputs, plus the velocities the sensor appends) and drive every
/// plant input, and the actuator's buffer must hold its longest plan.
pub(crate) fn check_controller(exp: &Experiment, problems: &mut Vec<Problem>) {
    let shape = match exp.controller.loop_shape(exp.run.period) {
        Ok(shape) => shape,
        Err(e) => {
            // An unreadable gains file is already reported (Experiment::resolve_hinf_gains),
            // also when the law that needs it is one the schedule switches to.
            use controller_node::ConfigError;
            let unread_gains = |e: &ConfigError| matches!(e, ConfigError::HinfGainsNotRead(_));
            match &e {
                e if unread_gains(e) => return,
                ConfigError::SwitchLaw { source, .. } if unread_gains(source) => return,
                _ => {}
            }
            problems.push(keyed_problem("controller", &e.to_string()));
            return;
        }
    };
    let strategy = exp.controller.strategy.as_str();
    let sensor_outputs = exp.sensor.channels + exp.sensor.velocity.channels.len();
    if shape.outputs != sensor_outputs {
        let velocities = match exp.sensor.velocity.channels.len() {
            0 => String::new(),
            n => format!(" plus {n} velocities (sensor.velocity.channels)"),
        };
        let what = match exp.controller.strategy {
            controller_node::StrategyKind::Mpc => {
                "controller.mpc's model has that many states (a, b); the sensor must send the full state (a plant with C = I, or velocities from sensor.velocity)"
            }
            controller_node::StrategyKind::Hinf => {
                "controller.hinf.plant has that many states; the sensor must send the full state"
            }
            controller_node::StrategyKind::Pid => "controller.pid.channels",
            controller_node::StrategyKind::Servo => "controller.servo.channels",
            _ => "controller.gpc.model has that many outputs",
        };
        problems.push(Problem::new(
            "controller.strategy",
            format!(
                "a law that reads what the sensor sends: {sensor_outputs} values (sensor.channels = {}{velocities})",
                exp.sensor.channels
            ),
            format!(
                "\"{strategy}\", which reads {} values per sample ({what})",
                shape.outputs
            ),
        ));
    }
    if shape.inputs != exp.actuator.inputs {
        problems.push(Problem::new(
            "controller.strategy",
            format!(
                "a law that drives the actuator's {} inputs (actuator.inputs, the plant's inputs)",
                exp.actuator.inputs
            ),
            format!("\"{strategy}\", which drives {} inputs", shape.inputs),
        ));
    }
    if exp.actuator.buffer_capacity < shape.longest_plan {
        problems.push(Problem::new(
            "actuator.buffer-capacity",
            format!(
                "at least the longest plan the controller sends, {} steps ({})",
                shape.longest_plan,
                longest_plan_source(exp)
            ),
            format!("{} steps", exp.actuator.buffer_capacity),
        ));
    }
}

/// Which key makes the controller's plans as long as they are, for messages.
fn longest_plan_source(exp: &Experiment) -> String {
    use controller_node::StrategyKind;
    let c = &exp.controller;
    std::iter::once(c.strategy)
        .chain(c.switch.iter().map(|s| s.strategy))
        .map(|kind| match kind {
            StrategyKind::GpcNcs => (
                c.gpc.gpc.hu_max + 1,
                format!("controller.gpc.gpc.hu-max + 1 = {}", c.gpc.gpc.hu_max + 1),
            ),
            StrategyKind::Mpc
                if c.mpc.feedback == ncs_control::mpc::MpcFeedback::Output
                    && c.mpc.compensation.enabled =>
            {
                (
                    2 * c.mpc.horizon,
                    format!(
                        "2 × controller.mpc.horizon = {} with controller.mpc.compensation",
                        2 * c.mpc.horizon
                    ),
                )
            }
            StrategyKind::Mpc => (
                c.mpc.horizon,
                format!("controller.mpc.horizon = {}", c.mpc.horizon),
            ),
            StrategyKind::Hinf => (
                c.hinf.sequence_length,
                format!(
                    "controller.hinf.sequence-length = {}",
                    c.hinf.sequence_length
                ),
            ),
            StrategyKind::GpcLocal | StrategyKind::Pid | StrategyKind::Servo => {
                (1, "one step".to_owned())
            }
        })
        .max_by_key(|(steps, _)| *steps)
        .map_or_else(String::new, |(_, text)| text)
}

/// A component's message that starts with its dotted key (`controller.gpc.gpc.hu-max = 70:
/// ...`) as a problem at that key; a message that names no key is put under `section`.
pub(crate) fn keyed_problem(section: &str, message: &str) -> Problem {
    let prefix = format!("{section}.");
    if message.starts_with(&prefix) {
        let end = message.find([' ', ':', '(', ',']).unwrap_or(message.len());
        Problem::message(message[..end].trim_end_matches('.'), message)
    } else {
        Problem::message(section, format!("{section}: {message}"))
    }
}

pub(crate) fn check_actuator(exp: &Experiment, problems: &mut Vec<Problem>) {
    use actuator_node::config::ConfigError;
    if exp.actuator.tick_offset() >= exp.run.period {
        problems.push(Problem::new(
            "actuator.tick-offset",
            format!("an offset below the period ({:?})", exp.run.period),
            format!("\"{}us\"", exp.actuator.tick_offset_us),
        ));
    }
    match exp.actuator.check() {
        Ok(()) => {}
        Err(ConfigError::Invalid {
            field,
            value,
            expected,
        }) => problems.push(Problem::new(format!("actuator.{field}"), expected, value)),
        Err(ConfigError::Length { field, got, inputs }) => problems.push(Problem::new(
            format!("actuator.{field}"),
            format!("0 or {inputs} values (one per input)"),
            format!("{got} values"),
        )),
        Err(other) => problems.push(Problem::new("actuator", "a valid actuator section", other)),
    }
}
