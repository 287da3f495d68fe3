//! Boxes: input boxes of the game and axis-aligned regions of the state space.

use serde::{Deserialize, Serialize};

/// A closed interval `[lo, hi]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

impl Interval {
    /// `[lo, hi]`; panics unless `lo <= hi`.
    pub fn new(lo: f64, hi: f64) -> Self {
        assert!(lo <= hi, "interval needs lo <= hi, got [{lo}, {hi}]");
        Self { lo, hi }
    }

    /// Whether `x` lies in the interval.
    pub fn contains(&self, x: f64) -> bool {
        self.lo <= x && x <= self.hi
    }

    /// Whether `other` lies inside `self`.
    pub fn contains_interval(&self, other: &Interval) -> bool {
        self.lo <= other.lo && other.hi <= self.hi
    }

    /// The end that maximises `q * x`; for `q == 0` the point of the interval nearest zero.
    pub fn argmax_linear(&self, q: f64) -> f64 {
        if q > 0.0 {
            self.hi
        } else if q < 0.0 {
            self.lo
        } else {
            0.0f64.clamp(self.lo, self.hi)
        }
    }

    /// The end that minimises `q * x`; for `q == 0` the point of the interval nearest zero.
    pub fn argmin_linear(&self, q: f64) -> f64 {
        self.argmax_linear(-q)
    }
}

/// A box of inputs `(a, w)`: longitudinal acceleration [m/s^2] and lateral velocity [m/s].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct InputBox {
    /// Longitudinal acceleration bounds [m/s^2].
    pub accel: Interval,
    /// Lateral velocity bounds [m/s].
    pub lateral_velocity: Interval,
}

impl InputBox {
    /// Whether `other` lies inside `self`.
    pub fn contains_box(&self, other: &InputBox) -> bool {
        self.accel.contains_interval(&other.accel) && self.lateral_velocity.contains_interval(&other.lateral_velocity)
    }
}

/// An axis-aligned region of `(dx, dv, dy)`; `None` leaves an axis unbounded.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Region {
    /// Bounds per axis.
    pub bounds: [Option<Interval>; 3],
}

impl Region {
    /// Whether the state lies in the region.
    pub fn contains(&self, s: [f64; 3]) -> bool {
        self.bounds.iter().zip(s).all(|(b, x)| b.is_none_or(|b| b.contains(x)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_extremes_of_an_interval() {
        let i = Interval::new(-4.0, 2.0);
        assert_eq!(i.argmax_linear(1.0), 2.0);
        assert_eq!(i.argmax_linear(-1.0), -4.0);
        assert_eq!(i.argmin_linear(1.0), -4.0);
        assert_eq!(i.argmax_linear(0.0), 0.0);
        assert_eq!(Interval::new(1.0, 3.0).argmax_linear(0.0), 1.0);
    }

    #[test]
    fn region_with_open_axes() {
        let r = Region { bounds: [Some(Interval::new(-8.0, 8.0)), None, Some(Interval::new(-2.0, 2.0))] };
        assert!(r.contains([0.0, 100.0, 1.0]));
        assert!(!r.contains([9.0, 0.0, 0.0]));
        assert!(!r.contains([0.0, 0.0, -2.5]));
    }
}
