//! Training data of the comfort model (docs/model.md section 3): states `(dx, dv, dy, da)` from
//! events, labelled by the nominal value (`V > 0` safe, `V <= 0` dangerous; off the grid by
//! the value function's extrapolation rule, so that every observed state counts), augmented
//! with synthetic states whose time to collision and cyclist acceleration are changed, and
//! mirrored in `dy`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::features::{Sample, mirrored};
use crate::data::event::CyclistEvent;
use crate::reach::{Encounter, ValueFunction};

/// One labelled state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LabelledState {
    /// `(dx, dv, dy, da)`: range [m], range rate [m/s], lateral range [m], cyclist
    /// acceleration [m/s^2].
    pub sample: Sample,
    /// The vehicle's speed [m/s] (the game with speed values the state with it).
    pub speed: f32,
    /// `V_nominal <= 0` there.
    pub dangerous: bool,
    /// Made by augmentation rather than observed.
    pub synthetic: bool,
}

/// How synthetic states are made.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Augmentation {
    /// Synthetic states per observed closing state.
    pub copies: usize,
    /// Range of the factor applied to the time to collision.
    pub ttc_scale: (f64, f64),
    /// Range of the synthetic cyclist acceleration [m/s^2].
    pub accel: (f64, f64),
}

/// Counts of a labelled set.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ClassBalance {
    /// Safe states.
    pub safe: usize,
    /// Dangerous states.
    pub dangerous: usize,
}

impl ClassBalance {
    /// Of a set of states.
    pub fn of(states: &[LabelledState]) -> Self {
        let dangerous = states.iter().filter(|s| s.dangerous).count();
        Self { safe: states.len() - dangerous, dangerous }
    }

    /// Dangerous share.
    pub fn dangerous_fraction(&self) -> f64 {
        self.dangerous as f64 / (self.safe + self.dangerous).max(1) as f64
    }
}

fn label(nominal: &ValueFunction, s: [f64; 3], speed: f64) -> Option<bool> {
    nominal.at(&Encounter::with_speed(s, speed)).ok().map(|v| v.value <= 0.0)
}

/// Every observed state of `events`, labelled (off the grid by the extrapolation rule).
pub fn observed_states<'a>(
    events: impl IntoIterator<Item = &'a CyclistEvent>,
    nominal: &ValueFunction,
) -> Vec<LabelledState> {
    let mut out = Vec::new();
    for e in events {
        for x in &e.samples {
            let s = [x.dx, x.dv, x.dy];
            if let Some(dangerous) = label(nominal, s, x.host_speed) {
                out.push(LabelledState {
                    sample: [x.dx as f32, x.dv as f32, x.dy as f32, x.cyclist_accel as f32],
                    speed: x.host_speed as f32,
                    dangerous,
                    synthetic: false,
                });
            }
        }
    }
    out
}

/// Synthetic states (docs/model.md section 3): for each observed closing state (`dx > 0`, `dv < 0`),
/// `copies` states with the time to collision `dx / -dv` scaled by a uniform factor (the
/// range rate changes, the range and lateral range stay) and a uniform cyclist
/// acceleration, labelled the same way. Seeded.
pub fn augment(
    observed: &[LabelledState],
    nominal: &ValueFunction,
    aug: &Augmentation,
    seed: u64,
) -> Vec<LabelledState> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    for s in observed {
        let [dx, dv, dy, _] = s.sample.map(f64::from);
        if !(dx > 0.0 && dv < 0.0) {
            continue;
        }
        let ttc = dx / -dv;
        for _ in 0..aug.copies {
            let new_ttc = ttc * rng.random_range(aug.ttc_scale.0..aug.ttc_scale.1);
            let new_dv = -dx / new_ttc.max(1e-3);
            let da = rng.random_range(aug.accel.0..aug.accel.1);
            let state = [dx, new_dv, dy];
            // The vehicle's speed as observed, the cyclist's within what it can ride.
            if let Some(dangerous) = label(nominal, state, f64::from(s.speed)) {
                out.push(LabelledState {
                    sample: [dx as f32, new_dv as f32, dy as f32, da as f32],
                    speed: s.speed,
                    dangerous,
                    synthetic: true,
                });
            }
        }
    }
    out
}

/// How many observed states are dangerous.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DangerShare {
    /// Observed states.
    pub states: usize,
    /// Those with `V_nominal <= 0`.
    pub dangerous: usize,
    /// Those off the value function's grid (valued by its extrapolation rule).
    pub off_grid: usize,
}

impl DangerShare {
    /// Dangerous share.
    pub fn dangerous_fraction(&self) -> f64 {
        self.dangerous as f64 / self.states.max(1) as f64
    }

    /// Off-grid share.
    pub fn off_grid_fraction(&self) -> f64 {
        self.off_grid as f64 / self.states.max(1) as f64
    }
}

/// The dangerous share of every observed state of `events` under `nominal` (none dropped).
pub fn danger_share<'a>(events: impl IntoIterator<Item = &'a CyclistEvent>, nominal: &ValueFunction) -> DangerShare {
    let mut share = DangerShare::default();
    for e in events {
        for x in &e.samples {
            if let Ok(v) = nominal.at(&Encounter::with_speed([x.dx, x.dv, x.dy], x.host_speed)) {
                share.states += 1;
                share.dangerous += usize::from(v.value <= 0.0);
                share.off_grid += usize::from(!v.inside());
            }
        }
    }
    share
}

/// `states` followed by their mirror images in `dy` (same labels: the game is symmetric).
pub fn with_mirrors(states: &[LabelledState]) -> Vec<LabelledState> {
    states.iter().copied().chain(states.iter().map(|s| LabelledState { sample: mirrored(s.sample), ..*s })).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reach::grid::{Axis, Grid};

    fn linear_value() -> ValueFunction {
        // V = dx - 10: dangerous closer than 10 m.
        let grid = Grid::new(vec![Axis::new(-20.0, 40.0, 61), Axis::new(-10.0, 10.0, 21), Axis::new(-4.0, 4.0, 9)]);
        let values = grid.map_states(|s| (s[0] - 10.0) as f32);
        let vehicle = crate::reach::sets::InputBox {
            accel: crate::reach::sets::Interval::new(-4.0, 2.0),
            lateral_velocity: crate::reach::sets::Interval::new(-1.0, 1.0),
        };
        ValueFunction::new(grid, crate::reach::Model::Paper { vehicle }, values, 1.0, 3.0)
    }

    #[test]
    fn augmentation_changes_ttc_and_acceleration_only() {
        let vf = linear_value();
        let observed =
            vec![LabelledState { sample: [20.0, -4.0, 1.0, 0.1], speed: 10.0, dangerous: false, synthetic: false }];
        let aug = Augmentation { copies: 50, ttc_scale: (0.5, 2.0), accel: (-3.0, 1.0) };
        let out = augment(&observed, &vf, &aug, 1);
        assert!(!out.is_empty());
        for s in &out {
            let [dx, dv, dy, da] = s.sample;
            assert_eq!((dx, dy), (20.0, 1.0));
            let ttc = dx / -dv;
            assert!((2.5 - 1e-3..=10.0 + 1e-3).contains(&ttc), "{ttc}");
            assert!((-3.0..1.0).contains(&da));
            assert!(s.synthetic && !s.dangerous);
        }
        // Opening states are not augmented.
        let opening =
            vec![LabelledState { sample: [20.0, 1.0, 1.0, 0.0], speed: 10.0, dangerous: false, synthetic: false }];
        assert!(augment(&opening, &vf, &aug, 1).is_empty());
    }

    #[test]
    fn mirrors_flip_dy_and_keep_labels() {
        let a = LabelledState { sample: [5.0, -2.0, 1.5, 0.3], speed: 10.0, dangerous: true, synthetic: false };
        let out = with_mirrors(&[a]);
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].sample, [5.0, -2.0, -1.5, 0.3]);
        assert!(out[1].dangerous && !out[1].synthetic);
    }
}
