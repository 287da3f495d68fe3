//! The game's and the solver's settings (the configuration's `[dynamics]` and
//! `[reachability]` sections; docs/model.md sections 1, 2 and 7).

use serde::{Deserialize, Serialize};

use super::grid::Axis;
use super::sets::{InputBox, Interval, REGION_AXES, Region};
use super::solver::{SpatialScheme, Stop};
use super::time::TimeScheme;
use crate::settings::{Range, SettingError, choice, count, number, positive};

/// The vehicle: its control box in the paper's game, and what the simulator's vehicle (and
/// the game with its speed) can do.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    /// Longitudinal acceleration `a_v` [m/s^2].
    pub accel: Interval,
    /// Lateral velocity `w_v` of the paper's game [m/s].
    pub lateral_velocity: Interval,
    /// Largest yaw angle to the road [rad] (the simulator's actions and the game with speed).
    pub max_yaw: f64,
    /// Top speed [m/s]: the speed stays in `[0, max_speed]`.
    pub max_speed: f64,
}

impl VehicleConfig {
    /// The control box of the paper's game.
    pub fn input_box(&self) -> InputBox {
        InputBox { accel: self.accel, lateral_velocity: self.lateral_velocity }
    }
}

/// Input bounds of the game and the collision disc.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsConfig {
    /// Radius `r` of the collision disc [m].
    pub collision_radius: f64,
    /// The vehicle.
    pub vehicle: VehicleConfig,
    /// The comfortable cyclist's disturbance box.
    pub cyclist_nominal: InputBox,
    /// The startled cyclist's disturbance box.
    pub cyclist_startled: InputBox,
    /// The cyclist's top speed [m/s]: its speed stays in `[0, cyclist_max_speed]` (the game
    /// with speed, and the simulator's driven cyclist).
    pub cyclist_max_speed: f64,
}

/// Which game the value functions solve.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum GameName {
    /// The game with the vehicle's speed, solved until it no longer changes
    /// (docs/model.md section 7; the default).
    #[serde(rename = "speed-4d")]
    Speed4d,
    /// The paper's game over `(dx, dv, dy)` to a fixed horizon (`config/paper.toml`).
    #[serde(rename = "paper-3d")]
    Paper3d,
}

impl GameName {
    /// The name in the configuration and sidecars.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Speed4d => "speed-4d",
            Self::Paper3d => "paper-3d",
        }
    }
}

/// Solver settings and the grids.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReachabilityConfig {
    /// The game solved.
    pub game: GameName,
    /// Spatial derivative scheme.
    pub spatial_scheme: SpatialScheme,
    /// Time integrator.
    pub time_scheme: TimeScheme,
    /// CFL number.
    pub cfl: f64,
    /// The solve takes the minimum over time and notes each node's time to unsafe every this
    /// horizon [s].
    pub tube_step: f64,
    /// The game with the vehicle's speed.
    pub speed: SpeedGameConfig,
    /// The paper's game.
    pub paper: PaperGameConfig,
}

/// How the game with speed is solved (`reachability.speed`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedGameConfig {
    /// The longest horizon solved [s]: a solve that has not settled by then says so.
    pub horizon: f64,
    /// The value is compared with that of this many seconds before [s].
    pub converge_every: f64,
    /// Settled: the largest change below this [m].
    pub tolerance: f64,
    /// Over the nodes with `|V|` at most this [m].
    pub band: f64,
    /// Keep a slice of `V_tau` every this horizon [s] (the value at other horizons).
    pub slice_step: f64,
    /// The grid over `(dx, v_c, dy, v)`.
    pub grid: SpeedGridConfig,
}

/// How the paper's game is solved (`reachability.paper`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperGameConfig {
    /// Horizon `T` of the avoid tube [s].
    pub horizon: f64,
    /// Keep a slice of `V_tau` every this horizon [s].
    pub slice_step: f64,
    /// The grid over `(dx, dv, dy)`.
    pub grid: GridConfig,
}

/// The paper's 3-D state grid `(dx, dv, dy)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridConfig {
    /// Longitudinal range axis [m].
    pub dx: Axis,
    /// Range-rate axis [m/s].
    pub dv: Axis,
    /// Lateral range axis [m].
    pub dy: Axis,
}

/// The 4-D grid `(dx, v_c, dy, v)` of the game with speed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedGridConfig {
    /// Longitudinal range axis [m].
    pub dx: Axis,
    /// The cyclist's speed [m/s], from 0 to `dynamics.cyclist_max_speed`.
    pub vc: Axis,
    /// Lateral range axis [m].
    pub dy: Axis,
    /// The vehicle's speed [m/s], from 0 to `dynamics.vehicle.max_speed`.
    pub v: Axis,
}

impl ReachabilityConfig {
    /// The active game's axes, in storage order.
    pub fn axes(&self) -> Vec<Axis> {
        match self.game {
            GameName::Speed4d => {
                let g = &self.speed.grid;
                vec![g.dx, g.vc, g.dy, g.v]
            }
            GameName::Paper3d => {
                let g = &self.paper.grid;
                vec![g.dx, g.dv, g.dy]
            }
        }
    }

    /// The active game's longest horizon [s] (its fixed one, or its cap).
    pub fn horizon(&self) -> f64 {
        match self.game {
            GameName::Speed4d => self.speed.horizon,
            GameName::Paper3d => self.paper.horizon,
        }
    }

    /// How often the active game keeps a slice [s].
    pub fn slice_step(&self) -> f64 {
        match self.game {
            GameName::Speed4d => self.speed.slice_step,
            GameName::Paper3d => self.paper.slice_step,
        }
    }

    /// When the active game's solve stops.
    pub fn stop(&self) -> Stop {
        match self.game {
            GameName::Speed4d => {
                let s = &self.speed;
                Stop::Converged { every: s.converge_every, tolerance: s.tolerance, band: s.band, cap: s.horizon }
            }
            GameName::Paper3d => Stop::At(self.paper.horizon),
        }
    }

    /// How many slices the active game keeps at most.
    pub fn slices(&self) -> usize {
        (self.horizon() / self.slice_step() + 1e-9).floor() as usize
    }

    /// The settings of a value function of the active game, as its sidecar and staleness
    /// checks see them: the shared ones and the active game's section.
    pub fn active(&self) -> serde_json::Value {
        let mut v = serde_json::json!({
            "game": self.game,
            "spatial_scheme": self.spatial_scheme,
            "time_scheme": self.time_scheme,
            "cfl": self.cfl,
            "tube_step": self.tube_step,
        });
        v[match self.game {
            GameName::Speed4d => "speed",
            GameName::Paper3d => "paper",
        }] = match self.game {
            GameName::Speed4d => serde_json::to_value(self.speed),
            GameName::Paper3d => serde_json::to_value(self.paper),
        }
        .expect("settings serialise");
        v
    }
}

impl DynamicsConfig {
    /// Checks every value against its allowed range; errors name the key within `[dynamics]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        let d = self;
        positive("collision_radius", d.collision_radius)?;
        ordered("vehicle.accel", d.vehicle.accel)?;
        ordered("vehicle.lateral_velocity", d.vehicle.lateral_velocity)?;
        for (name, b) in [("cyclist_nominal", &d.cyclist_nominal), ("cyclist_startled", &d.cyclist_startled)] {
            ordered(&format!("{name}.accel"), b.accel)?;
            ordered(&format!("{name}.lateral_velocity"), b.lateral_velocity)?;
        }
        number("vehicle.max_yaw", d.vehicle.max_yaw, Range::open(0.0, 1.5).unit("rad"))?;
        positive("vehicle.max_speed", d.vehicle.max_speed)?;
        positive("cyclist_max_speed", d.cyclist_max_speed)?;
        if !(d.vehicle.accel.lo < 0.0 && d.vehicle.accel.hi > 0.0) {
            return Err(SettingError::new(
                "vehicle.accel",
                d.vehicle.accel,
                "must hold braking (< 0) and speeding up (> 0)",
            ));
        }
        Ok(())
    }
}

fn check_axis(key: &str, axis: Axis) -> Result<(), SettingError> {
    if !(axis.min.is_finite() && axis.max.is_finite() && axis.min < axis.max) {
        return Err(SettingError::new(
            key,
            format!("{{ min = {}, max = {} }}", axis.min, axis.max),
            "needs finite min < max",
        ));
    }
    count(&format!("{key}.nodes"), axis.nodes, Range::closed(5.0, 2049.0))
}

fn check_slices(key: &str, step: f64, horizon: f64, tube_step: f64) -> Result<(), SettingError> {
    let multiple = (step / tube_step).round() * tube_step;
    if !(step.is_finite() && step >= tube_step && (step - multiple).abs() < 1e-9 && step <= horizon) {
        return Err(SettingError::new(key, step, "must be a multiple of reachability.tube_step, at most the horizon"));
    }
    if horizon / step > 1000.0 {
        return Err(SettingError::new(key, step, "keeps more than 1000 slices"));
    }
    Ok(())
}

impl ReachabilityConfig {
    /// Checks every value against its allowed range; errors name the key within
    /// `[reachability]`. (That the speed grid spans the speeds of `[dynamics]` is checked
    /// with it: [`ReachabilityConfig::validate_with`].)
    pub fn validate(&self) -> Result<(), SettingError> {
        let r = self;
        choice("game", &r.game);
        choice("spatial_scheme", &r.spatial_scheme);
        choice("time_scheme", &r.time_scheme);
        number("cfl", r.cfl, Range::open_closed(0.0, 1.0))?;
        positive("paper.horizon", r.paper.horizon)?;
        positive("speed.horizon", r.speed.horizon)?;
        if !(r.tube_step.is_finite() && r.tube_step > 0.0 && r.tube_step <= r.paper.horizon.min(r.speed.horizon)) {
            return Err(SettingError::new("tube_step", r.tube_step, "must be in (0, the horizons] s"));
        }
        if r.paper.horizon.max(r.speed.horizon) / r.tube_step > 100_000.0 {
            return Err(SettingError::new("tube_step", r.tube_step, "makes more than 100000 checkpoints"));
        }
        check_slices("paper.slice_step", r.paper.slice_step, r.paper.horizon, r.tube_step)?;
        check_slices("speed.slice_step", r.speed.slice_step, r.speed.horizon, r.tube_step)?;
        let s = &r.speed;
        let multiple = (s.converge_every / r.tube_step).round() * r.tube_step;
        if !(s.converge_every >= r.tube_step && (s.converge_every - multiple).abs() < 1e-9) {
            return Err(SettingError::new(
                "speed.converge_every",
                s.converge_every,
                "must be a multiple of reachability.tube_step",
            ));
        }
        positive("speed.tolerance", s.tolerance)?;
        positive("speed.band", s.band)?;
        let g = &r.paper.grid;
        for (name, axis) in [("paper.grid.dx", g.dx), ("paper.grid.dv", g.dv), ("paper.grid.dy", g.dy)] {
            check_axis(name, axis)?;
        }
        let g = &s.grid;
        for (name, axis) in
            [("speed.grid.dx", g.dx), ("speed.grid.vc", g.vc), ("speed.grid.dy", g.dy), ("speed.grid.v", g.v)]
        {
            check_axis(name, axis)?;
        }
        let cells: u64 = r.axes().iter().map(|a| a.nodes as u64).product();
        if cells > 200_000_000 {
            return Err(SettingError::new("grid", cells, "has more than 200,000,000 nodes (about 0.8 GB per array)"));
        }
        Ok(())
    }

    /// The checks across sections: the speed grid's `v` and `v_c` axes run from 0 to the
    /// speeds `dynamics` gives (their ends are where the dynamics saturate). Errors name the
    /// key within `[reachability]`.
    pub fn validate_with(&self, dynamics: &DynamicsConfig) -> Result<(), SettingError> {
        let g = &self.speed.grid;
        for (name, axis, top, of) in [
            ("speed.grid.v", g.v, dynamics.vehicle.max_speed, "dynamics.vehicle.max_speed"),
            ("speed.grid.vc", g.vc, dynamics.cyclist_max_speed, "dynamics.cyclist_max_speed"),
        ] {
            if axis.min != 0.0 || (axis.max - top).abs() > 1e-9 {
                return Err(SettingError::new(
                    name,
                    format!("{{ min = {}, max = {} }}", axis.min, axis.max),
                    &format!("must run from 0 to {of} ({top})"),
                ));
            }
        }
        Ok(())
    }
}

/// `r` must be an interval `[lo, hi]` with finite `lo <= hi`.
pub fn ordered(key: &str, r: Interval) -> Result<(), SettingError> {
    crate::settings::interval(key, r.lo, r.hi, r)
}

/// Every bounded axis of `r` must be ordered.
pub fn region_ordered(key: &str, r: &Region) -> Result<(), SettingError> {
    for (axis, range) in REGION_AXES.iter().zip(r.bounds) {
        if let Some(range) = range {
            ordered(&format!("{key}.{axis}"), range)?;
        }
    }
    Ok(())
}
