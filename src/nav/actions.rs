//! The discrete action set: every combination of `accel_levels` accelerations over the
//! vehicle's control range and `yaw_levels` yaw angles over `[-max_yaw, max_yaw]`.

use serde::{Deserialize, Serialize};

use super::settings::NavigationConfig;
use crate::reach::sets::Interval;

/// One discrete action.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Action {
    /// Index in the action set (the Q-network's output column).
    pub index: usize,
    /// Longitudinal acceleration [m/s^2].
    pub accel: f64,
    /// Yaw angle to the road, left positive [rad].
    pub yaw: f64,
}

/// The action set, indexed `accel_index * yaw_levels + yaw_index`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionSet {
    /// The accelerations, ascending [m/s^2].
    pub accels: Vec<f64>,
    /// The yaw angles, ascending [rad].
    pub yaws: Vec<f64>,
}

/// `n` evenly spaced values over `[lo, hi]` (the midpoint when `n == 1`).
fn levels(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if n == 1 {
        return vec![0.5 * (lo + hi)];
    }
    (0..n).map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64).collect()
}

impl ActionSet {
    /// The set of `navigation`'s levels over the vehicle's accelerations `accel` and yaw
    /// angles within `max_yaw` [rad].
    pub fn new(navigation: &NavigationConfig, accel: Interval, max_yaw: f64) -> Self {
        let (n, a) = (navigation, accel);
        Self { accels: levels(a.lo, a.hi, n.accel_levels), yaws: levels(-max_yaw, max_yaw, n.yaw_levels) }
    }

    /// Number of actions.
    pub fn len(&self) -> usize {
        self.accels.len() * self.yaws.len()
    }

    /// Whether the set is empty (never, for a valid configuration).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Action `index`; panics when out of range.
    pub fn get(&self, index: usize) -> Action {
        let n = self.yaws.len();
        Action { index, accel: self.accels[index / n], yaw: self.yaws[index % n] }
    }

    /// Every action, in index order.
    pub fn all(&self) -> impl Iterator<Item = Action> + '_ {
        (0..self.len()).map(|i| self.get(i))
    }

    /// The action whose (acceleration, lateral velocity at `speed`) is closest to `(accel,
    /// lateral_velocity)`, each axis scaled by the span of the control box.
    pub fn closest(&self, accel: f64, lateral_velocity: f64, speed: f64, spans: [f64; 2]) -> Action {
        let cost = |a: &Action| {
            let da = (a.accel - accel) / spans[0].max(1e-9);
            let dw = (speed * a.yaw.sin() - lateral_velocity) / spans[1].max(1e-9);
            da * da + dw * dw
        };
        self.all().min_by(|a, b| cost(a).total_cmp(&cost(b))).expect("the action set is not empty")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    #[test]
    fn default_set_is_the_grid_of_levels() {
        let set = ActionSet::from_config(&Config::defaults());
        assert_eq!(set.accels, vec![-4.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0]);
        assert_eq!(set.yaws.len(), 5);
        assert!((set.yaws[0] + 0.1).abs() < 1e-12 && set.yaws[2].abs() < 1e-12);
        assert_eq!(set.len(), 35);
        for a in set.all() {
            assert_eq!(set.get(a.index), a);
        }
    }

    #[test]
    fn closest_picks_hard_braking_and_steering() {
        let set = ActionSet::from_config(&Config::defaults());
        // Brake hardest, move right at 1 m/s: at 10 m/s the yaw -0.1 gives -1.0 m/s.
        let a = set.closest(-4.0, -1.0, 10.0, [6.0, 2.0]);
        assert_eq!(a.accel, -4.0);
        assert!((a.yaw + 0.1).abs() < 1e-12);
        // At standstill steering does nothing; every yaw ties and the first wins.
        let a = set.closest(2.0, 1.0, 0.0, [6.0, 2.0]);
        assert_eq!(a.accel, 2.0);
    }
}
