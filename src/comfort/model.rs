//! The comfort model as it is served: the exported autoencoder run through ONNX Runtime,
//! with the normalisation and threshold of its sidecar; and the comfort map it induces.

use ndarray::Array2;
use serde::{Deserialize, Serialize};

use super::dataset::Normalisation;
use crate::onnx::{OnnxMlp, OrtError};
use crate::reach::dynamics::DisturbanceField;
use crate::reach::grid::Grid;
use crate::reach::sets::InputBox;

/// The classifier's verdict.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ComfortLabel {
    /// Reconstruction error at or below the threshold: comfortable.
    Target,
    /// Above the threshold: uncomfortable.
    Outlier,
}

/// One classification.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Classification {
    /// Mean-squared reconstruction error of the normalised features.
    pub error: f32,
    /// The label.
    pub label: ComfortLabel,
}

/// The served comfort model.
#[derive(Debug)]
pub struct ComfortModel {
    mlp: OnnxMlp,
    /// The z-score applied to `(dx, dv, dy, da)`.
    pub normalisation: Normalisation,
    /// Errors above this are outliers.
    pub threshold: f32,
}

impl ComfortModel {
    /// From the ONNX bytes and the sidecar's normalisation and threshold.
    pub fn new(onnx: &[u8], normalisation: Normalisation, threshold: f32) -> Result<Self, OrtError> {
        Ok(Self { mlp: OnnxMlp::from_bytes(onnx, 4)?, normalisation, threshold })
    }

    /// Reconstruction errors of raw `(dx, dv, dy, da)` rows.
    pub fn errors(&self, rows: &[[f32; 4]]) -> Result<Vec<f32>, OrtError> {
        let mut out = Vec::with_capacity(rows.len());
        for chunk in rows.chunks(4096) {
            let x = Array2::from_shape_fn((chunk.len(), 4), |(i, d)| self.normalisation.apply(chunk[i])[d]);
            let y = self.mlp.run(x.view())?;
            for (xr, yr) in x.rows().into_iter().zip(y.rows()) {
                let e: f32 = xr.iter().zip(yr.iter()).map(|(a, b)| (a - b) * (a - b)).sum::<f32>() / 4.0;
                out.push(e);
            }
        }
        Ok(out)
    }

    /// Classifies raw `(dx, dv, dy, da)` rows.
    pub fn classify(&self, rows: &[[f32; 4]]) -> Result<Vec<Classification>, OrtError> {
        Ok(self
            .errors(rows)?
            .into_iter()
            .map(|error| Classification {
                error,
                label: if error > self.threshold { ComfortLabel::Outlier } else { ComfortLabel::Target },
            })
            .collect())
    }

    /// The comfort map on `grid` (MODEL.md 3.5): a node is uncomfortable when the classifier
    /// says `outlier` for at least half of `da_samples` cyclist accelerations spanning the
    /// nominal range; there the cyclist gets the `startled` box, elsewhere `nominal`.
    pub fn comfort_field(
        &self,
        grid: &Grid,
        nominal: InputBox,
        startled: InputBox,
        da_samples: usize,
    ) -> Result<DisturbanceField, OrtError> {
        let (lo, hi) = (nominal.accel.lo, nominal.accel.hi);
        let das: Vec<f32> = (0..da_samples)
            .map(|m| if da_samples == 1 { (lo + hi) / 2.0 } else { lo + (hi - lo) * m as f64 / (da_samples - 1) as f64 } as f32)
            .collect();
        let [n0, n1, n2] = grid.shape();
        let mut index = ndarray::Array3::<u8>::zeros((n0, n1, n2));
        let nodes: Vec<[usize; 3]> =
            (0..n0).flat_map(|i| (0..n1).flat_map(move |j| (0..n2).map(move |k| [i, j, k]))).collect();
        for chunk in nodes.chunks(4096 / da_samples.max(1)) {
            let rows: Vec<[f32; 4]> = chunk
                .iter()
                .flat_map(|&n| {
                    let s = grid.state(n);
                    das.iter().map(move |&da| [s[0] as f32, s[1] as f32, s[2] as f32, da])
                })
                .collect();
            let labels = self.classify(&rows)?;
            for (node, verdicts) in chunk.iter().zip(labels.chunks(da_samples)) {
                let outliers = verdicts.iter().filter(|c| c.label == ComfortLabel::Outlier).count();
                index[*node] = u8::from(2 * outliers >= da_samples);
            }
        }
        Ok(DisturbanceField::PerNode { boxes: vec![nominal, startled], index })
    }
}
