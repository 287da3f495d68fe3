//! Boxes: input boxes of the game and axis-aligned regions of the state space. The
//! configuration reads them as they are (an interval is a two-element array, `[lo, hi]`).

use std::fmt;

use serde::{Deserialize, Serialize};

/// A closed interval `[lo, hi]`, written as a two-element array.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "[f64; 2]", into = "[f64; 2]")]
pub struct Interval {
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

impl From<[f64; 2]> for Interval {
    /// Unchecked: the configuration checks `lo <= hi` with the key's name.
    fn from([lo, hi]: [f64; 2]) -> Self {
        Self { lo, hi }
    }
}

impl From<Interval> for [f64; 2] {
    fn from(r: Interval) -> Self {
        [r.lo, r.hi]
    }
}

impl fmt::Display for Interval {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[{}, {}]", self.lo, self.hi)
    }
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
#[serde(deny_unknown_fields)]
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

/// An axis-aligned region of `(dx, dv, dy)`; `None` leaves an axis unbounded. Written as a
/// table of the bounded axes, `{dx = [-10, 10], dy = [-2.5, 2.5]}`.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
#[serde(from = "RegionAxes", into = "RegionAxes")]
pub struct Region {
    /// Bounds per axis.
    pub bounds: [Option<Interval>; 3],
}

/// The names of a region's axes, in order.
pub const REGION_AXES: [&str; 3] = ["dx", "dv", "dy"];

/// How a region is written: one optional interval per axis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RegionAxes {
    /// Bounds on dx [m].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    dx: Option<Interval>,
    /// Bounds on dv [m/s].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    dv: Option<Interval>,
    /// Bounds on dy [m].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    dy: Option<Interval>,
}

impl From<RegionAxes> for Region {
    fn from(r: RegionAxes) -> Self {
        Self { bounds: [r.dx, r.dv, r.dy] }
    }
}

impl From<Region> for RegionAxes {
    fn from(r: Region) -> Self {
        let [dx, dv, dy] = r.bounds;
        Self { dx, dv, dy }
    }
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
    fn boxes_read_as_the_configuration_writes_them() {
        let r: Region = toml::from_str("dx = [-10.0, 10.0]\ndy = [-2.5, 2.5]").unwrap();
        assert_eq!(r.bounds, [Some(Interval::new(-10.0, 10.0)), None, Some(Interval::new(-2.5, 2.5))]);
        assert_eq!(toml::to_string(&r).unwrap(), "dx = [-10.0, 10.0]\ndy = [-2.5, 2.5]\n");
        assert!(toml::from_str::<Region>("dz = [0.0, 1.0]").is_err());
        let b: InputBox = toml::from_str("accel = [-4.0, 2.0]\nlateral_velocity = [-1.0, 1.0]").unwrap();
        assert_eq!(b.accel, Interval::new(-4.0, 2.0));
        assert_eq!(Interval::new(-1.0, 2.5).to_string(), "[-1, 2.5]");
    }

    #[test]
    fn region_with_open_axes() {
        let r = Region { bounds: [Some(Interval::new(-8.0, 8.0)), None, Some(Interval::new(-2.0, 2.0))] };
        assert!(r.contains([0.0, 100.0, 1.0]));
        assert!(!r.contains([9.0, 0.0, 0.0]));
        assert!(!r.contains([0.0, 0.0, -2.5]));
    }
}
