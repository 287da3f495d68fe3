//! The reachability problem of docs/model.md: the game, its grid, the failure target, the
//! input boxes and the scheme. The solver receives all of it as data (`app::reach_problem`
//! builds it from the configuration).

use std::ops::ControlFlow;

use ndarray::ArrayD;

use super::dynamics::speed::SpeedGame;
use super::dynamics::{CyclistVehicleGame, DisturbanceField, GameView, SpeedGameView};
use super::grid::Grid;
use super::sets::{InputBox, Region};
use super::solver::{Progress, Solution, SolveError, SolverSettings, solve_avoid_tube};
use super::value::{Model, ValueFunction};

/// Everything the solver needs except the disturbance field.
#[derive(Clone, Debug)]
pub struct ReachProblem {
    /// The state grid: `(dx, dv, dy)` for the paper's game, `(dx, v_c, dy, v)` for the game
    /// with the vehicle's speed.
    pub grid: Grid,
    /// Which game, with the vehicle of each.
    pub model: Model,
    /// `g(s) = sqrt(dx^2 + dy^2) - r` at the nodes [m].
    pub target: ArrayD<f32>,
    /// The collision radius `r` [m].
    pub collision_radius: f64,
    /// The comfortable cyclist's box.
    pub nominal: InputBox,
    /// The startled cyclist's box.
    pub startled: InputBox,
    /// Numerical scheme and when to stop.
    pub settings: SolverSettings,
}

/// A game with its disturbance field.
#[derive(Clone, Debug, PartialEq)]
pub enum Game {
    /// The paper's (docs/model.md section 1).
    Paper(CyclistVehicleGame),
    /// The one with the vehicle's speed (docs/model.md section 7).
    Speed(SpeedGame),
}

impl Game {
    /// The cyclist's disturbance field.
    pub fn cyclist(&self) -> &DisturbanceField {
        match self {
            Self::Paper(g) => &g.cyclist,
            Self::Speed(g) => &g.cyclist,
        }
    }
}

/// The collision target `g(s) = sqrt(dx^2 + dy^2) - r` on `grid` (`dx` and `dy` are axes 0
/// and 2 in both games).
pub fn collision_target(grid: &Grid, radius: f64) -> ArrayD<f32> {
    grid.map_states(|s| (s[0].hypot(s[2]) - radius) as f32)
}

impl ReachProblem {
    /// The problem of `model` on `grid` with collision radius `r` and these cyclist boxes.
    pub fn new(
        grid: Grid,
        model: Model,
        collision_radius: f64,
        [nominal, startled]: [InputBox; 2],
        settings: SolverSettings,
    ) -> Self {
        assert_eq!(grid.dim(), model.dim(), "a grid of the model's axes");
        Self {
            target: collision_target(&grid, collision_radius),
            collision_radius,
            grid,
            model,
            nominal,
            startled,
            settings,
        }
    }

    /// The game with `field` as the cyclist's boxes.
    pub fn game(&self, field: DisturbanceField) -> Game {
        match self.model {
            Model::Paper { vehicle } => Game::Paper(CyclistVehicleGame { vehicle, cyclist: field }),
            Model::Speed { vehicle, cyclist_max_speed } => {
                Game::Speed(SpeedGame { vehicle, cyclist_max_speed, cyclist: field })
            }
        }
    }

    /// The game with the nominal cyclist box everywhere (Fisac '19's baseline).
    pub fn nominal_game(&self) -> Game {
        self.game(DisturbanceField::Uniform(self.nominal))
    }

    /// The startled box inside `regions` (of the relative state), the nominal one elsewhere.
    pub fn field_of_regions(&self, regions: &[Region]) -> DisturbanceField {
        let model = self.model;
        DisturbanceField::from_regions(&self.grid, |s| model.relative(s), self.nominal, self.startled, regions)
    }

    /// The value function of `game`'s solution, with the game's cyclist boxes, each node's
    /// time to unsafe and the tube's slices.
    pub fn solved(&self, solution: &Solution, game: &Game) -> ValueFunction {
        ValueFunction::new(
            self.grid.clone(),
            self.model,
            solution.values.clone(),
            self.collision_radius,
            solution.horizon,
        )
        .with_cyclist(game.cyclist().clone())
        .with_time_to_unsafe(solution.time_to_unsafe.clone(), solution.converged)
        .with_tube(solution.slice_horizons.clone(), solution.tube.clone())
    }

    /// Solves the avoid tube of `game`.
    pub fn solve(
        &self,
        game: &Game,
        observer: impl FnMut(Progress) -> ControlFlow<()>,
    ) -> Result<Solution, SolveError> {
        let (grid, target, settings) = (&self.grid, self.target.view(), self.settings);
        match game {
            Game::Paper(g) => match g.view(grid) {
                GameView::Uniform(d) => solve_avoid_tube::<3, _>(grid, &d, target, settings, observer),
                GameView::PerNode(d) => solve_avoid_tube::<3, _>(grid, &d, target, settings, observer),
            },
            Game::Speed(g) => match g.view(grid) {
                SpeedGameView::Uniform(d) => solve_avoid_tube::<4, _>(grid, &d, target, settings, observer),
                SpeedGameView::PerNode(d) => solve_avoid_tube::<4, _>(grid, &d, target, settings, observer),
            },
        }
    }
}
