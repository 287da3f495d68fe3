//! What the configuration builds: the reachability problem, the comfort map of configured
//! boxes, the split settings.

use crate::comfort::ComfortMapSource;
use crate::config::Config;
use crate::reach::{Axis, DisturbanceField, Grid, ReachProblem, SolverSettings};
use crate::store::events::SplitSettings;

/// The problem of a (validated) configuration.
pub fn reach_problem(config: &Config) -> ReachProblem {
    let r = &config.reachability;
    let g = &r.grid;
    let grid = Grid::new([g.dx, g.dv, g.dy].map(|a| Axis::new(a.min, a.max, a.nodes)));
    let d = &config.dynamics;
    ReachProblem::new(
        grid,
        d.collision_radius,
        [d.vehicle, d.cyclist_nominal, d.cyclist_startled],
        r.horizon,
        SolverSettings { spatial: r.spatial_scheme, time: r.time_scheme, cfl: r.cfl, tube_step: Some(r.tube_step) },
    )
}

/// The configured splits: `data.split_seed`, `evaluation.test_events`,
/// `data.validation_fraction`.
pub fn split_settings(config: &Config) -> SplitSettings {
    SplitSettings {
        seed: config.data.split_seed,
        test_events: config.evaluation.test_events,
        validation_fraction: config.data.validation_fraction,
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
        Self::new(&config.navigation, config.dynamics.vehicle.accel)
    }
}
