//! The game's and the solver's settings (the configuration's `[dynamics]` and
//! `[reachability]` sections; docs/model.md sections 1 and 2).

use serde::{Deserialize, Serialize};

use super::grid::Axis;
use super::sets::{InputBox, Interval, REGION_AXES, Region};
use super::solver::SpatialScheme;
use super::time::TimeScheme;
use crate::settings::{SettingError, positive};

/// Input bounds of the game and the collision disc.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsConfig {
    /// Radius `r` of the collision disc [m].
    pub collision_radius: f64,
    /// The vehicle's control box.
    pub vehicle: InputBox,
    /// The comfortable cyclist's disturbance box.
    pub cyclist_nominal: InputBox,
    /// The startled cyclist's disturbance box.
    pub cyclist_startled: InputBox,
}

/// Solver settings and the grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReachabilityConfig {
    /// Horizon `T` of the avoid tube [s].
    pub horizon: f64,
    /// Spatial derivative scheme.
    pub spatial_scheme: SpatialScheme,
    /// Time integrator.
    pub time_scheme: TimeScheme,
    /// CFL number.
    pub cfl: f64,
    /// The solve keeps `V_tau` at every multiple of this horizon [s] (the tube behind the
    /// time to unsafe and the value at other horizons).
    pub tube_step: f64,
    /// The state grid.
    pub grid: GridConfig,
}

/// The 3-D state grid `(dx, dv, dy)`.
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

impl DynamicsConfig {
    /// Checks every value against its allowed range; errors name the key within `[dynamics]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        let d = self;
        positive("collision_radius", d.collision_radius)?;
        for (name, b) in [
            ("vehicle", &d.vehicle),
            ("cyclist_nominal", &d.cyclist_nominal),
            ("cyclist_startled", &d.cyclist_startled),
        ] {
            ordered(&format!("{name}.accel"), b.accel)?;
            ordered(&format!("{name}.lateral_velocity"), b.lateral_velocity)?;
        }
        Ok(())
    }
}

impl ReachabilityConfig {
    /// Checks every value against its allowed range; errors name the key within `[reachability]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        let r = self;
        positive("horizon", r.horizon)?;
        if !(r.cfl > 0.0 && r.cfl <= 1.0) {
            return Err(SettingError::new("cfl", r.cfl, "must be in (0, 1]"));
        }
        if !(r.tube_step.is_finite() && r.tube_step > 0.0 && r.tube_step <= r.horizon) {
            return Err(SettingError::new("tube_step", r.tube_step, "must be in (0, reachability.horizon] s"));
        }
        if r.horizon / r.tube_step > 1000.0 {
            return Err(SettingError::new("tube_step", r.tube_step, "keeps more than 1000 horizons"));
        }
        for (name, axis) in [("dx", r.grid.dx), ("dv", r.grid.dv), ("dy", r.grid.dy)] {
            let key = format!("grid.{name}");
            if !(axis.min.is_finite() && axis.max.is_finite() && axis.min < axis.max) {
                return Err(SettingError::new(
                    &key,
                    format!("{{ min = {}, max = {} }}", axis.min, axis.max),
                    "needs finite min < max",
                ));
            }
            if !(5..=2049).contains(&axis.nodes) {
                return Err(SettingError::new(&format!("{key}.nodes"), axis.nodes, "must be in [5, 2049]"));
            }
        }
        let cells = r.grid.dx.nodes * r.grid.dv.nodes * r.grid.dy.nodes;
        if cells > 200_000_000 {
            return Err(SettingError::new("grid", cells, "has more than 200,000,000 nodes (about 0.8 GB per array)"));
        }
        Ok(())
    }
}

/// `r` must be an interval `[lo, hi]` with finite `lo <= hi`.
pub fn ordered(key: &str, r: Interval) -> Result<(), SettingError> {
    if r.lo.is_finite() && r.hi.is_finite() && r.lo <= r.hi {
        Ok(())
    } else {
        Err(SettingError::new(key, r, "must be [lo, hi] with finite lo <= hi"))
    }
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
