//! The reachability problem of MODEL.md built from the configuration: grid, failure target,
//! input boxes, horizon and scheme. The solver receives all of it as data.

use std::ops::ControlFlow;

use ndarray::Array3;

use super::dynamics::{CyclistVehicleGame, DisturbanceField, GameView};
use super::grid::{Axis, Grid};
use super::sets::{InputBox, Interval, Region};
use super::solver::{Progress, Solution, SolveError, SolverSettings, solve_avoid_tube};
use crate::config::{AxisConfig, ComfortMapSource, Config, InputBoxConfig, Range, RegionConfig};

/// Everything the solver needs except the disturbance field.
#[derive(Clone, Debug)]
pub struct ReachProblem {
    /// The state grid.
    pub grid: Grid,
    /// `g(s) = sqrt(dx^2 + dy^2) - r` at the nodes [m].
    pub target: Array3<f32>,
    /// The collision radius `r` [m].
    pub collision_radius: f64,
    /// The vehicle's control box.
    pub vehicle: InputBox,
    /// The comfortable cyclist's box.
    pub nominal: InputBox,
    /// The startled cyclist's box.
    pub startled: InputBox,
    /// Horizon `T` [s].
    pub horizon: f64,
    /// Numerical scheme.
    pub settings: SolverSettings,
}

fn interval(r: Range) -> Interval {
    Interval::new(r.lo, r.hi)
}

fn input_box(b: &InputBoxConfig) -> InputBox {
    InputBox { accel: interval(b.accel), lateral_velocity: interval(b.lateral_velocity) }
}

fn region(b: &RegionConfig) -> Region {
    Region { bounds: [b.dx.map(interval), b.dv.map(interval), b.dy.map(interval)] }
}

fn axis(a: &AxisConfig) -> Axis {
    Axis::new(a.min, a.max, a.nodes)
}

/// The collision target `g(s) = sqrt(dx^2 + dy^2) - r` on `grid`.
pub fn collision_target(grid: &Grid, radius: f64) -> Array3<f32> {
    grid.map_states(|s| (s[0].hypot(s[2]) - radius) as f32)
}

impl ReachProblem {
    /// The problem of a (validated) configuration.
    pub fn from_config(config: &Config) -> Self {
        let r = &config.reachability;
        let grid = Grid::new([axis(&r.grid.dx), axis(&r.grid.dv), axis(&r.grid.dy)]);
        let d = &config.dynamics;
        Self {
            target: collision_target(&grid, d.collision_radius),
            collision_radius: d.collision_radius,
            grid,
            vehicle: input_box(&d.vehicle),
            nominal: input_box(&d.cyclist_nominal),
            startled: input_box(&d.cyclist_startled),
            horizon: r.horizon,
            settings: SolverSettings { spatial: r.spatial_scheme, time: r.time_scheme, cfl: r.cfl },
        }
    }

    /// The game with the nominal cyclist box everywhere (Fisac '19's baseline).
    pub fn nominal_game(&self) -> CyclistVehicleGame {
        CyclistVehicleGame { vehicle: self.vehicle, cyclist: DisturbanceField::Uniform(self.nominal) }
    }

    /// The game with the startled box where `field` says so.
    pub fn game(&self, field: DisturbanceField) -> CyclistVehicleGame {
        CyclistVehicleGame { vehicle: self.vehicle, cyclist: field }
    }

    /// The configured comfort map as a disturbance field, if the configuration has one that
    /// needs no learned model (`None` for `none` and `learned`).
    pub fn configured_comfort_field(&self, config: &Config) -> Option<DisturbanceField> {
        match config.comfort.map {
            ComfortMapSource::None | ComfortMapSource::Learned => None,
            ComfortMapSource::Boxes => {
                let regions: Vec<Region> = config.comfort.discomfort_boxes.iter().map(region).collect();
                Some(DisturbanceField::from_regions(&self.grid, self.nominal, self.startled, &regions))
            }
        }
    }

    /// The value function of a solution of this problem.
    pub fn value_function(&self, values: Array3<f32>) -> super::ValueFunction {
        super::ValueFunction::new(self.grid, values, self.collision_radius)
    }

    /// The interaction zone of the learned comfort map (`comfort.zone`).
    pub fn comfort_zone(&self, config: &Config) -> Region {
        Self::comfort_zone_of(config)
    }

    /// The interaction zone of a configuration (`comfort.zone`).
    pub fn comfort_zone_of(config: &Config) -> Region {
        region(&config.comfort.zone)
    }

    /// Solves the avoid tube of `game`.
    pub fn solve(
        &self,
        game: &CyclistVehicleGame,
        observer: impl FnMut(Progress) -> ControlFlow<()>,
    ) -> Result<Solution, SolveError> {
        let target = self.target.view();
        match game.view(&self.grid) {
            GameView::Uniform(g) => solve_avoid_tube(&self.grid, &g, target, self.horizon, self.settings, observer),
            GameView::PerNode(g) => solve_avoid_tube(&self.grid, &g, target, self.horizon, self.settings, observer),
        }
    }
}
