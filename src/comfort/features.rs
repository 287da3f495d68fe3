//! The comfort model's inputs: features computed from a sample `(dx, dv, dy, da)`, and the
//! z-score that normalises them (docs/model.md section 3).
//!
//! The paper feeds the four raw quantities. Derived kinematic features (the lateral range's
//! magnitude, the range, the closing rate) can be added or swapped in by configuration, which
//! is how `cyclesafe study comfort` compares them.

use ndarray::{Array2, ArrayView2, Axis};
use serde::{Deserialize, Serialize};

/// A raw sample: range [m], range rate [m/s], lateral range [m], cyclist acceleration [m/s^2].
pub type Sample = [f32; 4];

/// One input of the comfort model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Feature {
    /// Longitudinal range `dx` [m].
    Dx,
    /// Range rate `dv` [m/s].
    Dv,
    /// Lateral range `dy` [m] (signed: the cyclist to the left is positive).
    Dy,
    /// `|dy|` [m]: the lateral range whichever side the cyclist is on.
    AbsDy,
    /// The cyclist's acceleration `da` [m/s^2].
    Da,
    /// `sqrt(dx^2 + dy^2)` [m].
    Range,
    /// `-dx dv / max(dx^2 + dy^2, 1 m^2)` [1/s]: the rate at which the longitudinal gap
    /// closes relative to the distance (an inverse time to collision; negative when opening).
    ClosingRate,
}

impl Feature {
    /// The feature of one sample.
    pub fn of(self, [dx, dv, dy, da]: Sample) -> f32 {
        match self {
            Self::Dx => dx,
            Self::Dv => dv,
            Self::Dy => dy,
            Self::AbsDy => dy.abs(),
            Self::Da => da,
            Self::Range => dx.hypot(dy),
            Self::ClosingRate => -dx * dv / (dx * dx + dy * dy).max(1.0),
        }
    }

    /// Whether the feature changes sign with `dy` (so that mirrored samples differ).
    pub fn is_odd_in_dy(self) -> bool {
        self == Self::Dy
    }

    /// The name used in configuration and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Dx => "dx",
            Self::Dv => "dv",
            Self::Dy => "dy",
            Self::AbsDy => "abs-dy",
            Self::Da => "da",
            Self::Range => "range",
            Self::ClosingRate => "closing-rate",
        }
    }
}

/// The sample mirrored in the lateral range (the game is symmetric under `dy -> -dy`).
pub fn mirrored([dx, dv, dy, da]: Sample) -> Sample {
    [dx, dv, -dy, da]
}

/// The features of `samples`, one row each.
pub fn feature_rows(features: &[Feature], samples: &[Sample]) -> Array2<f32> {
    Array2::from_shape_fn((samples.len(), features.len()), |(i, j)| features[j].of(samples[i]))
}

/// Per-feature mean and standard deviation for the z-score.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// Means.
    pub mean: Vec<f32>,
    /// Standard deviations (at least 1e-6).
    pub std: Vec<f32>,
}

impl Normalisation {
    /// From the feature rows.
    pub fn fit(rows: ArrayView2<'_, f32>) -> Self {
        let x = rows.mapv(f64::from);
        let n = x.nrows().max(1) as f64;
        let mean = x.sum_axis(Axis(0)) / n;
        let var = (&x - &mean).mapv(|v| v * v).sum_axis(Axis(0)) / n;
        Self {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std: var.iter().map(|&v| (v.sqrt() as f32).max(1e-6)).collect(),
        }
    }

    /// The z-scores of `rows`, in place.
    pub fn apply(&self, rows: &mut Array2<f32>) {
        for mut r in rows.rows_mut() {
            for (j, v) in r.iter_mut().enumerate() {
                *v = (*v - self.mean[j]) / self.std[j];
            }
        }
    }
}

/// How samples become the model's rows: features, z-score, and whether a state is scored
/// together with its mirror image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InputMap {
    /// The features, in column order.
    pub features: Vec<Feature>,
    /// Their z-score.
    pub normalisation: Normalisation,
    /// Score a state as the mean of its and its mirror image's scores. Only needed when a
    /// feature is odd in `dy`; with even features a state and its mirror have the same row.
    pub symmetrise: bool,
}

impl InputMap {
    /// The map of `features` with `normalisation`; `mirror` asks for symmetric scores.
    pub fn new(features: Vec<Feature>, normalisation: Normalisation, mirror: bool) -> Self {
        let symmetrise = mirror && features.iter().any(|f| f.is_odd_in_dy());
        Self { features, normalisation, symmetrise }
    }

    /// Width of a row.
    pub fn width(&self) -> usize {
        self.features.len()
    }

    /// The normalised rows of `samples`.
    pub fn rows(&self, samples: &[Sample]) -> Array2<f32> {
        let mut rows = feature_rows(&self.features, samples);
        self.normalisation.apply(&mut rows);
        rows
    }

    /// Scores of `samples` by `score` on their rows (averaged with their mirror images' when
    /// symmetrising).
    pub fn try_score<E>(
        &self,
        samples: &[Sample],
        mut score: impl FnMut(ArrayView2<'_, f32>) -> Result<Vec<f32>, E>,
    ) -> Result<Vec<f64>, E> {
        let direct = score(self.rows(samples).view())?;
        if !self.symmetrise {
            return Ok(direct.into_iter().map(f64::from).collect());
        }
        let flipped: Vec<Sample> = samples.iter().map(|&s| mirrored(s)).collect();
        let mirror = score(self.rows(&flipped).view())?;
        Ok(direct.iter().zip(&mirror).map(|(&a, &b)| 0.5 * (f64::from(a) + f64::from(b))).collect())
    }

    /// [`InputMap::try_score`] for a score that cannot fail.
    pub fn score(&self, samples: &[Sample], score: impl Fn(ArrayView2<'_, f32>) -> Vec<f32>) -> Vec<f64> {
        match self.try_score(samples, |rows| Ok::<_, std::convert::Infallible>(score(rows))) {
            Ok(v) => v,
            Err(never) => match never {},
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_of_a_sample() {
        let s = [3.0, -6.0, -4.0, 0.5];
        let all =
            [Feature::Dx, Feature::Dv, Feature::Dy, Feature::AbsDy, Feature::Da, Feature::Range, Feature::ClosingRate];
        let got: Vec<f32> = all.iter().map(|f| f.of(s)).collect();
        // Closing at 6 m/s from 3 m ahead, 5 m away: 18 / 25 per second.
        assert_eq!(got, vec![3.0, -6.0, -4.0, 4.0, 0.5, 5.0, 0.72]);
        // Right behind and opening: a negative closing rate; no blow-up at zero range.
        assert!(Feature::ClosingRate.of([-2.0, -3.0, 0.0, 0.0]) < 0.0);
        assert_eq!(Feature::ClosingRate.of([0.0, -3.0, 0.0, 0.0]), 0.0);
        for f in all {
            let even = f.of(s) == f.of(mirrored(s));
            assert_eq!(even, !f.is_odd_in_dy(), "{}", f.as_str());
        }
    }

    #[test]
    fn symmetrised_scores_are_even_in_dy() {
        let norm = Normalisation { mean: vec![0.0; 4], std: vec![1.0; 4] };
        let odd = InputMap::new(vec![Feature::Dx, Feature::Dv, Feature::Dy, Feature::Da], norm.clone(), true);
        assert!(odd.symmetrise);
        // A score that sees the sign of dy.
        let score = |rows: ArrayView2<'_, f32>| rows.rows().into_iter().map(|r| r[2].max(0.0)).collect::<Vec<f32>>();
        let s = [[1.0, 2.0, 3.0, 0.0], [1.0, 2.0, -3.0, 0.0]];
        assert_eq!(odd.score(&s, score), vec![1.5, 1.5]);
        let plain = InputMap::new(odd.features.clone(), norm.clone(), false);
        assert_eq!(plain.score(&s, score), vec![3.0, 0.0]);
        // Even features need no mirror.
        assert!(!InputMap::new(vec![Feature::Dx, Feature::AbsDy], norm, true).symmetrise);
    }

    #[test]
    fn normalisation_is_a_z_score() {
        let mut rows = ndarray::array![[1.0f32, 2.0, 3.0, 4.0], [3.0, 2.0, 5.0, 0.0]];
        let n = Normalisation::fit(rows.view());
        assert_eq!(n.mean, vec![2.0, 2.0, 4.0, 2.0]);
        n.apply(&mut rows);
        assert_eq!(rows.row(0).to_vec(), vec![-1.0, 0.0, -1.0, 1.0]);
        assert!(n.std[1] > 0.0);
    }
}
