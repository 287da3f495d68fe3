//! Hamilton-Jacobi reachability: the numerical core.
//!
//! One idea per file, each tested beside it: [`grid`] (axes, interpolation), [`sets`]
//! (boxes), [`dynamics`] (what the solver needs of a game, and the cyclist-vehicle game),
//! [`upwind`] (one-sided derivatives), [`boundary`] (ghost nodes), [`time`] (TVD stages),
//! [`solver`] (the loop), [`value`]
//! (queries), [`closed_form`] (a known answer) and [`problem`] (the configured problem). Nothing here knows of HTTP, the database or
//! learning.

pub mod boundary;
pub mod closed_form;
pub mod compare;
pub mod dynamics;
pub mod grid;
pub mod problem;
pub mod sets;
pub mod settings;
pub mod solver;
pub mod time;
pub mod upwind;
pub mod value;

pub use dynamics::speed::{SpeedGame, SpeedVehicle};
pub use dynamics::{CyclistVehicleGame, DisturbanceField};
pub use grid::{Axis, Grid, MAX_DIM, Point};
pub use problem::{Game, ReachProblem};
pub use settings::{DynamicsConfig, GameName, GridConfig, ReachabilityConfig};
pub use solver::{Progress, Solution, SolveError, SolverSettings, Stop, checkpoints};
pub use value::{
    Control, Encounter, Model, StateError, StateQuery, TimeToUnsafe, TimedQuery, Tube, ValueFunction,
    ValueFunctionName, ValueRule, Valued,
};
