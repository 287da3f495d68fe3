//! What the configuration builds: the reachability problem, the comfort map of configured
//! boxes, the split settings.

use crate::comfort::ComfortMapSource;
use crate::config::Config;
use crate::reach::{Axis, DisturbanceField, GameName, Grid, Model, ReachProblem, SolverSettings, SpeedVehicle};
use crate::store::events::SplitSettings;

/// The value functions a configuration computes: the nominal one, and the comfort-aware one
/// unless `comfort.map` is `"none"`.
pub fn value_function_names(config: &Config) -> Vec<crate::reach::ValueFunctionName> {
    use crate::reach::ValueFunctionName;
    if config.comfort.map == ComfortMapSource::None {
        vec![ValueFunctionName::Nominal]
    } else {
        ValueFunctionName::ALL.to_vec()
    }
}

/// The policies a configuration serves: fisac19, and ours when it has a comfort map (whose
/// value function rewards ours).
pub fn served_policies(config: &Config) -> Vec<crate::nav::PolicyName> {
    use crate::nav::PolicyName;
    if config.comfort.map == ComfortMapSource::None { vec![PolicyName::Fisac19] } else { PolicyName::ALL.to_vec() }
}

/// The longest horizon a value of the configured game answers [s]: the game with speed's cap
/// (a value converged before it answers up to it with the converged value; one that did not
/// converge was solved to it), or the paper's game's fixed horizon.
pub fn value_horizon(config: &Config) -> f64 {
    match config.reachability.game {
        GameName::Speed4d => config.reachability.speed.horizon,
        GameName::Paper3d => config.reachability.paper.horizon,
    }
}

/// The problem of a (validated) configuration: the game `reachability.game` names, on its
/// grid, solved as its section says.
pub fn reach_problem(config: &Config) -> ReachProblem {
    let r = &config.reachability;
    let grid = Grid::new(r.axes().into_iter().map(|a| Axis::new(a.min, a.max, a.nodes)).collect());
    let d = &config.dynamics;
    let model = match r.game {
        GameName::Paper3d => Model::Paper { vehicle: d.vehicle.input_box() },
        GameName::Speed4d => Model::Speed {
            vehicle: SpeedVehicle {
                accel: d.vehicle.accel,
                max_yaw: d.vehicle.max_yaw,
                max_speed: d.vehicle.max_speed,
            },
            cyclist_max_speed: d.cyclist_max_speed,
        },
    };
    let settings = SolverSettings {
        spatial: r.spatial_scheme,
        time: r.time_scheme,
        cfl: r.cfl,
        checkpoint: r.tube_step,
        slice_every: Some(r.slice_step()),
        stop: r.stop(),
    };
    ReachProblem::new(grid, model, d.collision_radius, [d.cyclist_nominal, d.cyclist_startled], settings)
}

/// The configured splits: `data.split_seed`, `evaluation.test_events`,
/// `data.validation_fraction`.
pub fn split_settings(config: &Config) -> SplitSettings {
    SplitSettings {
        seed: config.data.split_seed,
        test_events: config.evaluation.test_events,
        validation_fraction: config.data.validation_fraction,
        scenes: config.data.scenes,
    }
}

/// The configured comfort map as a disturbance field, if the configuration has one that
/// needs no learned model (`None` for `none` and `learned`).
pub fn configured_comfort_field(config: &Config, problem: &ReachProblem) -> Option<DisturbanceField> {
    match config.comfort.map {
        ComfortMapSource::None | ComfortMapSource::Learned => None,
        ComfortMapSource::Boxes => Some(problem.field_of_regions(&config.comfort.discomfort_boxes)),
    }
}

impl crate::nav::NavSettings {
    /// The navigation settings of `config` (its `[navigation]` section in its game).
    pub fn from_config(config: &Config) -> Self {
        Self::new(&config.navigation, &config.dynamics)
    }
}

impl crate::nav::ActionSet {
    /// The discrete actions of `config`.
    pub fn from_config(config: &Config) -> Self {
        Self::new(&config.navigation, config.dynamics.vehicle.accel, config.dynamics.vehicle.max_yaw)
    }
}
