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
            "sensor.period-ms",
            format!(
                "the run's control period ({}, from run.period)",
                units::format_duration(exp.run.period)
            ),
            format!("{} ms", exp.sensor.period_ms),
        ));
    }
}

/// The controller checks itself against the run's period (it builds its strategy); the message
/// names the key inside `[controller]`.
pub(crate) fn check_controller(exp: &Experiment, problems: &mut Vec<Problem>) {
    if let Err(e) = exp.controller.check(exp.run.period) {
        // An unreadable gains file is already reported (Experiment::resolve_hinf_gains), also
        // when the law that needs it is one the schedule switches to.
        use controller_node::ConfigError;
        let unread_gains = |e: &ConfigError| matches!(e, ConfigError::HinfGainsNotRead(_));
        match &e {
            e if unread_gains(e) => return,
            ConfigError::SwitchLaw { source, .. } if unread_gains(source) => return,
            _ => {}
        }
        problems.push(Problem::new(
            "controller",
            "a controller that can be built",
            e,
        ));
    }
}

pub(crate) fn check_actuator(exp: &Experiment, problems: &mut Vec<Problem>) {
    use actuator_node::config::ConfigError;
    if exp.actuator.tick_offset() >= exp.run.period {
        problems.push(Problem::new(
            "actuator.tick-offset-us",
            format!("an offset below the period ({:?})", exp.run.period),
            exp.actuator.tick_offset_us,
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
