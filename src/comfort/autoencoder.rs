//! The comfort autoencoder, trained with candle: a symmetric MLP on the four normalised
//! features, ReLU between layers, mean-squared reconstruction error, Adam, seeded.

use candle_core::Tensor;
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::nn::Mlp;
use crate::onnx::DenseLayer;

/// Width of the feature vector `(dx, dv, dy, da)`.
pub const FEATURES: usize = 4;

/// Training settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    /// Encoder widths after the input, the last being the code (mirrored by the decoder).
    pub encoder: Vec<usize>,
    /// Passes over the data.
    pub epochs: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Seed of the initial weights and the minibatch order.
    pub seed: u64,
}

/// The training curve.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LossCurve {
    /// Mean training loss per epoch.
    pub train: Vec<f64>,
    /// Mean reconstruction error of the held-out safe states per epoch.
    pub validation: Vec<f64>,
}

/// A trained (or initialised) autoencoder.
pub struct Autoencoder {
    net: Mlp,
}

type Result<T> = std::result::Result<T, candle_core::Error>;

impl Autoencoder {
    /// Layer widths `4 -> encoder... -> mirrored -> 4`, weights drawn with Kaiming-uniform
    /// bounds from `seed`.
    pub fn new(encoder: &[usize], seed: u64) -> Result<Self> {
        let mut widths = vec![FEATURES];
        widths.extend_from_slice(encoder);
        widths.extend(encoder.iter().rev().skip(1));
        widths.push(FEATURES);
        Ok(Self { net: Mlp::new(&widths, seed)? })
    }

    /// Reconstruction of a `[n, 4]` batch.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.net.forward(x)
    }

    fn tensor(&self, rows: &[[f32; FEATURES]]) -> Result<Tensor> {
        self.net.tensor(rows.iter().flatten().copied().collect(), FEATURES)
    }

    /// Per-row mean-squared reconstruction errors of normalised rows.
    pub fn errors(&self, rows: &[[f32; FEATURES]]) -> Result<Vec<f32>> {
        let mut out = Vec::with_capacity(rows.len());
        for chunk in rows.chunks(8192) {
            let x = self.tensor(chunk)?;
            let e = (self.forward(&x)? - &x)?.sqr()?.mean(1)?;
            out.extend(e.to_vec1::<f32>()?);
        }
        Ok(out)
    }

    /// Reconstructions of normalised rows (for comparing with ONNX Runtime).
    pub fn reconstruct(&self, rows: &[[f32; FEATURES]]) -> Result<Vec<[f32; FEATURES]>> {
        let y = self.forward(&self.tensor(rows)?)?.to_vec2::<f32>()?;
        Ok(y.into_iter().map(|r| std::array::from_fn(|d| r[d])).collect())
    }

    /// Trains on `train` (normalised safe states), tracking the error on `validation`.
    /// `progress` sees (epoch, train loss).
    pub fn train(
        &self,
        train: &[[f32; FEATURES]],
        validation: &[[f32; FEATURES]],
        s: &TrainSettings,
        mut progress: impl FnMut(usize, f64),
    ) -> Result<LossCurve> {
        let vars = self.net.vars();
        let params = ParamsAdamW { lr: s.learning_rate, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 };
        let mut opt = AdamW::new(vars, params)?;
        let mut rng = ChaCha8Rng::seed_from_u64(s.seed ^ 0x9e37_79b9_7f4a_7c15);
        let mut order: Vec<usize> = (0..train.len()).collect();
        let mut curve = LossCurve::default();
        let mut batch = Vec::with_capacity(s.batch_size);
        for epoch in 0..s.epochs {
            order.shuffle(&mut rng);
            let (mut sum, mut batches) = (0.0, 0usize);
            for idx in order.chunks(s.batch_size.max(1)) {
                batch.clear();
                batch.extend(idx.iter().map(|&i| train[i]));
                let x = self.tensor(&batch)?;
                let loss = (self.forward(&x)? - &x)?.sqr()?.mean_all()?;
                opt.backward_step(&loss)?;
                sum += f64::from(loss.to_scalar::<f32>()?);
                batches += 1;
            }
            let train_loss = sum / batches.max(1) as f64;
            let val = self.errors(validation)?;
            curve.train.push(train_loss);
            curve.validation.push(val.iter().map(|&e| f64::from(e)).sum::<f64>() / val.len().max(1) as f64);
            progress(epoch + 1, train_loss);
        }
        Ok(curve)
    }

    /// The layers for ONNX export.
    pub fn dense_layers(&self) -> Result<Vec<DenseLayer>> {
        self.net.dense_layers()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(epochs: usize) -> TrainSettings {
        TrainSettings { encoder: vec![16, 8, 2], epochs, batch_size: 64, learning_rate: 3e-3, seed: 5 }
    }

    /// Points on a 2-D plane embedded in 4-D: a 2-D code can reconstruct them.
    fn plane(n: usize, seed: u64) -> Vec<[f32; 4]> {
        use rand::Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let (a, b): (f32, f32) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
                [a, b, 0.5 * a - b, a + 0.25 * b]
            })
            .collect()
    }

    #[test]
    fn learns_the_training_manifold_and_flags_points_off_it() {
        let ae = Autoencoder::new(&settings(0).encoder, 5).unwrap();
        let data = plane(2000, 1);
        let before = ae.errors(&data).unwrap().iter().sum::<f32>() / 2000.0;
        let curve = ae.train(&data, &plane(200, 2), &settings(60), |_, _| {}).unwrap();
        let after = ae.errors(&plane(200, 3)).unwrap().iter().sum::<f32>() / 200.0;
        assert!(after < 0.2 * before, "{before} -> {after}");
        assert!(curve.train.last().unwrap() < &curve.train[0]);
        // Far off the plane the error is much larger.
        let off = ae.errors(&[[0.9, -0.9, 0.9, -0.9], [-0.8, -0.8, 0.8, 0.8]]).unwrap();
        assert!(off.iter().all(|&e| e > 10.0 * after), "{off:?} vs {after}");
    }

    #[test]
    fn training_is_reproducible_for_a_seed() {
        let data = plane(500, 1);
        let run = || {
            let ae = Autoencoder::new(&settings(0).encoder, 5).unwrap();
            ae.train(&data, &data[..50], &settings(3), |_, _| {}).unwrap()
        };
        assert_eq!(run(), run());
    }
}
