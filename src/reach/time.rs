//! Explicit total-variation-diminishing time integrators in Shu-Osher form.
//!
//! Every stage is `V_next = keep * V_n + advance * (V_in + dt * L(V_in))`, where `V_in` is
//! the previous stage's result (the step's start for the first stage).

use serde::{Deserialize, Serialize};

/// Explicit time integrator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TimeScheme {
    /// Forward Euler (first order).
    Euler,
    /// Total-variation-diminishing Runge-Kutta, second order (Heun).
    TvdRk2,
    /// Total-variation-diminishing Runge-Kutta, third order (Shu-Osher).
    TvdRk3,
}

/// One stage's convex-combination coefficients.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stage {
    /// Weight of the value at the start of the step.
    pub keep: f32,
    /// Weight of the forward-Euler update of the previous stage.
    pub advance: f32,
}

const EULER: [Stage; 1] = [Stage { keep: 0.0, advance: 1.0 }];
const TVD_RK2: [Stage; 2] = [Stage { keep: 0.0, advance: 1.0 }, Stage { keep: 0.5, advance: 0.5 }];
const TVD_RK3: [Stage; 3] = [
    Stage { keep: 0.0, advance: 1.0 },
    Stage { keep: 0.75, advance: 0.25 },
    Stage { keep: 1.0 / 3.0, advance: 2.0 / 3.0 },
];

impl TimeScheme {
    /// The stages of one step.
    pub fn stages(self) -> &'static [Stage] {
        match self {
            Self::Euler => &EULER,
            Self::TvdRk2 => &TVD_RK2,
            Self::TvdRk3 => &TVD_RK3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Integrates y' = y over [0, 1] in `n` steps with the stage form.
    fn integrate_growth(scheme: TimeScheme, n: usize) -> f64 {
        let dt = 1.0 / n as f64;
        let mut y = 1.0f64;
        for _ in 0..n {
            let mut stage_value = y;
            for s in scheme.stages() {
                stage_value = f64::from(s.keep) * y + f64::from(s.advance) * (stage_value + dt * stage_value);
            }
            y = stage_value;
        }
        y
    }

    #[test]
    fn orders_of_accuracy_on_exponential_growth() {
        for (scheme, order) in [(TimeScheme::Euler, 1.0), (TimeScheme::TvdRk2, 2.0), (TimeScheme::TvdRk3, 3.0)] {
            let e1 = (integrate_growth(scheme, 20) - std::f64::consts::E).abs();
            let e2 = (integrate_growth(scheme, 40) - std::f64::consts::E).abs();
            let observed = (e1 / e2).log2();
            assert!((observed - order).abs() < 0.15, "{scheme:?}: order {observed}");
        }
    }

    #[test]
    fn stages_are_convex_combinations() {
        for scheme in [TimeScheme::Euler, TimeScheme::TvdRk2, TimeScheme::TvdRk3] {
            for s in scheme.stages() {
                assert!((s.keep + s.advance - 1.0).abs() < 1e-7 && s.keep >= 0.0 && s.advance > 0.0);
            }
        }
    }
}
