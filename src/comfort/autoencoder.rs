//! The comfort autoencoder: a symmetric MLP on the normalised features, ReLU between layers,
//! mean-squared reconstruction error, Adam, seeded.

use ndarray::{Array2, ArrayView2};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::nn::{Adam, Gradients, Mlp, Workspace};
use crate::onnx::DenseLayer;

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
#[derive(Clone, Debug)]
pub struct Autoencoder {
    net: Mlp,
}

impl Autoencoder {
    /// Layer widths `inputs -> encoder... -> mirrored -> inputs`, weights drawn from `seed`.
    pub fn new(inputs: usize, encoder: &[usize], seed: u64) -> Self {
        let mut widths = vec![inputs];
        widths.extend_from_slice(encoder);
        widths.extend(encoder.iter().rev().skip(1));
        widths.push(inputs);
        Self { net: Mlp::new(&widths, seed) }
    }

    /// Input (and output) width.
    pub fn inputs(&self) -> usize {
        self.net.inputs()
    }

    /// Reconstructions of normalised rows.
    pub fn reconstruct(&self, rows: ArrayView2<'_, f32>) -> Array2<f32> {
        self.net.forward(rows)
    }

    /// Per-row mean-squared reconstruction errors of normalised rows.
    pub fn errors(&self, rows: ArrayView2<'_, f32>) -> Vec<f32> {
        let mut out = Vec::with_capacity(rows.nrows());
        let mut ws = Workspace::default();
        let width = rows.ncols() as f32;
        for chunk in rows.axis_chunks_iter(ndarray::Axis(0), 8192) {
            let y = self.net.forward_with(chunk, &mut ws);
            out.extend(
                chunk
                    .rows()
                    .into_iter()
                    .zip(y.rows())
                    .map(|(x, y)| x.iter().zip(y).map(|(a, b)| (a - b) * (a - b)).sum::<f32>() / width),
            );
        }
        out
    }

    /// Trains on `train` (normalised safe states), tracking the error on `validation`.
    /// `progress` sees (epoch, train loss).
    pub fn train(
        &mut self,
        train: ArrayView2<'_, f32>,
        validation: ArrayView2<'_, f32>,
        s: &TrainSettings,
        mut progress: impl FnMut(usize, f64),
    ) -> LossCurve {
        let mut opt = Adam::new(&self.net, s.learning_rate);
        let mut grads = Gradients::zeros_like(&self.net);
        let mut ws = Workspace::default();
        let mut rng = ChaCha8Rng::seed_from_u64(s.seed ^ 0x9e37_79b9_7f4a_7c15);
        let mut order: Vec<usize> = (0..train.nrows()).collect();
        let mut curve = LossCurve::default();
        let width = train.ncols();
        let mut batch = Array2::<f32>::zeros((0, width));
        for epoch in 0..s.epochs {
            order.shuffle(&mut rng);
            let (mut sum, mut batches) = (0.0, 0usize);
            for idx in order.chunks(s.batch_size.max(1)) {
                if batch.nrows() != idx.len() {
                    batch = Array2::zeros((idx.len(), width));
                }
                for (r, &i) in idx.iter().enumerate() {
                    batch.row_mut(r).assign(&train.row(i));
                }
                let y = self.net.forward_with(batch.view(), &mut ws);
                // Loss: the mean over all entries of the squared error.
                let scale = 2.0 / (idx.len() * width) as f32;
                let diff = &y - &batch;
                let loss = diff.iter().map(|d| f64::from(d * d)).sum::<f64>() / (idx.len() * width) as f64;
                let grad = diff * scale;
                self.net.backward(&mut ws, grad.view(), &mut grads);
                opt.step(&mut self.net, &grads);
                sum += loss;
                batches += 1;
            }
            let train_loss = sum / batches.max(1) as f64;
            let val = self.errors(validation);
            curve.train.push(train_loss);
            curve.validation.push(val.iter().map(|&e| f64::from(e)).sum::<f64>() / val.len().max(1) as f64);
            progress(epoch + 1, train_loss);
        }
        curve
    }

    /// The layers for ONNX export.
    pub fn dense_layers(&self) -> Vec<DenseLayer> {
        self.net.dense_layers()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn settings(epochs: usize) -> TrainSettings {
        TrainSettings { encoder: vec![16, 8, 2], epochs, batch_size: 64, learning_rate: 3e-3, seed: 5 }
    }

    /// Points on a 2-D plane embedded in 4-D: a 2-D code can reconstruct them.
    fn plane(n: usize, seed: u64) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Array2::zeros((n, 4));
        for mut r in out.rows_mut() {
            let (a, b): (f32, f32) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            r.assign(&ndarray::arr1(&[a, b, 0.5 * a - b, a + 0.25 * b]));
        }
        out
    }

    #[test]
    fn learns_the_training_manifold_and_flags_points_off_it() {
        let mut ae = Autoencoder::new(4, &settings(0).encoder, 5);
        let data = plane(2000, 1);
        let before = ae.errors(data.view()).iter().sum::<f32>() / 2000.0;
        let curve = ae.train(data.view(), plane(200, 2).view(), &settings(60), |_, _| {});
        let after = ae.errors(plane(200, 3).view()).iter().sum::<f32>() / 200.0;
        assert!(after < 0.2 * before, "{before} -> {after}");
        assert!(curve.train.last().unwrap() < &curve.train[0]);
        // Far off the plane the error is much larger.
        let off = ae.errors(ndarray::array![[0.9, -0.9, 0.9, -0.9], [-0.8, -0.8, 0.8, 0.8]].view());
        assert!(off.iter().all(|&e| e > 10.0 * after), "{off:?} vs {after}");
    }

    #[test]
    fn training_is_reproducible_for_a_seed() {
        let data = plane(500, 1);
        let run = || {
            let mut ae = Autoencoder::new(4, &settings(0).encoder, 5);
            ae.train(data.view(), data.slice(ndarray::s![..50, ..]), &settings(3), |_, _| {})
        };
        assert_eq!(run(), run());
    }
}
