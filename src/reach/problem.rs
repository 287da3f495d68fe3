//! The reachability problem of docs/model.md: grid, failure target, input boxes, horizon and
//! scheme. The solver receives all of it as data (`app::reach_problem` builds it from the
//! configuration).

use std::ops::ControlFlow;

use ndarray::Array3;

use super::dynamics::{CyclistVehicleGame, DisturbanceField, GameView};
use super::grid::Grid;
use super::sets::{InputBox, Region};
use super::solver::{Progress, Solution, SolveError, SolverSettings, solve_avoid_tube};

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

/// The collision target `g(s) = sqrt(dx^2 + dy^2) - r` on `grid`.
pub fn collision_target(grid: &Grid, radius: f64) -> Array3<f32> {
    grid.map_states(|s| (s[0].hypot(s[2]) - radius) as f32)
}

impl ReachProblem {
    /// The problem on `grid` with collision radius `r` and these boxes.
    pub fn new(
        grid: Grid,
        collision_radius: f64,
        [vehicle, nominal, startled]: [InputBox; 3],
        horizon: f64,
        settings: SolverSettings,
    ) -> Self {
        Self {
            target: collision_target(&grid, collision_radius),
            collision_radius,
            grid,
            vehicle,
            nominal,
            startled,
            horizon,
            settings,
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

    /// The startled box inside `regions`, the nominal one elsewhere.
    pub fn field_of_regions(&self, regions: &[Region]) -> DisturbanceField {
        DisturbanceField::from_regions(&self.grid, self.nominal, self.startled, regions)
    }

    /// The value function of solved values of this problem (without its game or tube).
    pub fn value_function(&self, values: Array3<f32>) -> super::ValueFunction {
        super::ValueFunction::new(self.grid, values, self.collision_radius)
    }

    /// The value function of `game`'s solution, with the game's cyclist boxes and the tube.
    pub fn solved(&self, solution: &Solution, game: &CyclistVehicleGame) -> super::ValueFunction {
        self.value_function(solution.values.clone())
            .with_cyclist(game.cyclist.clone())
            .with_tube(solution.horizons.clone(), solution.tube.clone())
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
