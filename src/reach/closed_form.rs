//! The closed-form value of the longitudinal game (no lateral motion, `dy = 0`).
//!
//! With `w_v = w_c = 0` and `dy = 0` the game is one-dimensional in `dx` with
//! `g = |dx| - r`. While the cyclist is ahead (`dx > 0`) safety grows with `dx`, so the
//! vehicle brakes hardest and the cyclist brakes hardest: relative acceleration
//! `a_ahead = a_c_lo - a_v_lo`. While it is behind, the vehicle speeds away and the cyclist
//! speeds up: `a_behind = a_c_hi - a_v_hi`. The relative position is monotone in the
//! relative acceleration history, so these constant strategies are optimal, and
//! `V = min_{t in [0, T]} |dx(t)| - r` along `dx(t) = dx + dv t + a t^2 / 2`, with `-r` as soon
//! as the range would change sign (the two would have met).

/// The game's data for the closed form.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LongitudinalGame {
    /// Relative acceleration while the cyclist is ahead [m/s^2].
    pub accel_ahead: f64,
    /// Relative acceleration while the cyclist is behind [m/s^2].
    pub accel_behind: f64,
    /// Collision radius [m].
    pub radius: f64,
    /// Horizon [s].
    pub horizon: f64,
}

/// Minimum over `t in [0, T]` of `x + v t + a t^2 / 2`.
fn min_over_horizon(x: f64, v: f64, a: f64, horizon: f64) -> f64 {
    let at = |t: f64| x + v * t + 0.5 * a * t * t;
    let mut m = x.min(at(horizon));
    if a > 0.0 {
        let vertex = -v / a;
        if vertex > 0.0 && vertex < horizon {
            m = m.min(at(vertex));
        }
    }
    m
}

/// The first `t` in `[0, T]` at which `x + v t + a t^2 / 2` falls to `r`, from `x`; `Some(0)`
/// when `x <= r` already.
fn first_reach(x: f64, v: f64, a: f64, r: f64, horizon: f64) -> Option<f64> {
    let c = x - r;
    if c <= 0.0 {
        return Some(0.0);
    }
    // The smallest non-negative root of a/2 t^2 + v t + c = 0.
    let root = if a == 0.0 {
        (v < 0.0).then(|| c / -v)
    } else {
        let disc = v * v - 2.0 * a * c;
        (disc >= 0.0).then(|| {
            let sq = disc.sqrt();
            [(-v - sq) / a, (-v + sq) / a].into_iter().filter(|t| *t >= 0.0).fold(f64::INFINITY, f64::min)
        })
    };
    root.filter(|t| *t <= horizon)
}

impl LongitudinalGame {
    /// The time to unsafe of `(dx, dv)`: the first time within the horizon at which the
    /// worst-case range reaches the collision radius (0 inside it); `None` when it stays
    /// outside for the whole horizon. `value` is `<= 0` exactly where this is `Some`.
    pub fn time_to_unsafe(&self, dx: f64, dv: f64) -> Option<f64> {
        if dx.abs() <= self.radius {
            Some(0.0)
        } else if dx > 0.0 {
            first_reach(dx, dv, self.accel_ahead, self.radius, self.horizon)
        } else {
            first_reach(-dx, -dv, -self.accel_behind, self.radius, self.horizon)
        }
    }

    /// The safety value `V(dx, dv)` over the horizon.
    pub fn value(&self, dx: f64, dv: f64) -> f64 {
        let closest = if dx > 0.0 {
            min_over_horizon(dx, dv, self.accel_ahead, self.horizon)
        } else if dx < 0.0 {
            // Mirror: the cyclist behind is the cyclist ahead in -dx.
            min_over_horizon(-dx, -dv, -self.accel_behind, self.horizon)
        } else {
            0.0
        };
        closest.max(0.0) - self.radius
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GAME: LongitudinalGame = LongitudinalGame { accel_ahead: 2.0, accel_behind: -1.0, radius: 1.0, horizon: 3.0 };

    #[test]
    fn opening_gap_keeps_the_current_clearance() {
        assert_eq!(GAME.value(10.0, 0.0), 9.0);
        assert_eq!(GAME.value(10.0, 3.0), 9.0);
        assert_eq!(GAME.value(-10.0, -3.0), 9.0);
    }

    #[test]
    fn closing_gap_stops_at_the_vertex_within_the_horizon() {
        // dx = 10, dv = -4, a = 2: vertex at t = 2 s, range 10 - 16/4 = 6.
        assert!((GAME.value(10.0, -4.0) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn closing_gap_beyond_the_horizon_uses_the_range_at_t() {
        // dx = 30, dv = -8, a = 2: vertex at 4 s > 3 s; range at 3 s = 30 - 24 + 9 = 15.
        assert!((GAME.value(30.0, -8.0) - 14.0).abs() < 1e-12);
    }

    #[test]
    fn time_to_unsafe_is_where_the_value_at_that_horizon_crosses_zero() {
        // dx = 5, dv = -8, a = 2: 4 - 8 t + t^2 = 0 at t = 4 - sqrt(12).
        let t = GAME.time_to_unsafe(5.0, -8.0).unwrap();
        assert!((t - (4.0 - 12f64.sqrt())).abs() < 1e-12, "{t}");
        assert_eq!(GAME.time_to_unsafe(0.5, 3.0), Some(0.0));
        assert_eq!(GAME.time_to_unsafe(10.0, 0.0), None);
        // Everywhere: V at a horizon just past the time to unsafe is <= 0, just before > 0,
        // and the time exists exactly where V over the whole horizon is <= 0.
        for i in -40..=40 {
            for j in -20..=20 {
                let (dx, dv) = (0.5 * f64::from(i), 0.5 * f64::from(j));
                let at = |h: f64| LongitudinalGame { horizon: h, ..GAME }.value(dx, dv);
                match GAME.time_to_unsafe(dx, dv) {
                    None => assert!(GAME.value(dx, dv) > 0.0, "({dx}, {dv})"),
                    Some(t) => {
                        assert!(at(t + 1e-9) <= 1e-6, "({dx}, {dv}) at {t}: {}", at(t + 1e-9));
                        if t > 1e-6 {
                            assert!(at(t - 1e-6) > 0.0, "({dx}, {dv}) before {t}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn meeting_is_a_collision() {
        assert_eq!(GAME.value(5.0, -8.0), -1.0);
        assert_eq!(GAME.value(0.0, 0.0), -1.0);
        // Cyclist 3 m behind and 4 m/s faster, vehicle can only open at 1 m/s^2: meets.
        assert_eq!(GAME.value(-3.0, 4.0), -1.0);
    }
}
