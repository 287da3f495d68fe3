//! The comfort model as it is served: the exported autoencoder run through ONNX Runtime,
//! with the inputs, normalisation and threshold of its sidecar; and the comfort map it
//! induces (docs/model.md section 3).

use ndarray::{ArrayD, IxDyn};
use serde::{Deserialize, Serialize};

use super::features::{InputMap, Sample};
use crate::onnx::{OnnxMlp, OrtError};
use crate::reach::Model;
use crate::reach::dynamics::DisturbanceField;
use crate::reach::grid::Grid;
use crate::reach::sets::{InputBox, Region};

/// The classifier's verdict.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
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
    /// Mean-squared reconstruction error of the normalised features (with `mirror`, the mean
    /// of the sample's and its mirror image's).
    pub error: f32,
    /// The label.
    pub label: ComfortLabel,
}

/// The served comfort model: the exported autoencoder through ONNX Runtime (what the
/// service answers with), and the same network run by `nn::Mlp`, whose results do not depend
/// on the CPU (what the comfort map, an artifact, is made with).
#[derive(Debug)]
pub struct ComfortModel {
    mlp: OnnxMlp,
    native: crate::nn::Mlp,
    /// How samples become the network's rows.
    pub inputs: InputMap,
    /// Errors above this are outliers.
    pub threshold: f32,
}

impl ComfortModel {
    /// From the ONNX bytes and the sidecar's inputs and threshold.
    pub fn new(onnx: &[u8], inputs: InputMap, threshold: f32) -> Result<Self, OrtError> {
        let native = crate::nn::Mlp::from_onnx(onnx).map_err(|e| {
            OrtError::Contract(format!("the comfort model is not an MLP of this project's export: {e}"))
        })?;
        Ok(Self { mlp: OnnxMlp::from_bytes(onnx, inputs.width())?, native, inputs, threshold })
    }

    /// Reconstruction errors of raw `(dx, dv, dy, da)` samples, the network run by `run`.
    fn errors_by(
        &self,
        samples: &[Sample],
        run: impl Fn(ndarray::ArrayView2<'_, f32>) -> Result<ndarray::Array2<f32>, OrtError>,
    ) -> Result<Vec<f32>, OrtError> {
        let mut out = Vec::with_capacity(samples.len());
        let width = self.inputs.width() as f32;
        for chunk in samples.chunks(4096) {
            let scores = self.inputs.try_score(chunk, |rows| {
                let y = run(rows)?;
                Ok(rows
                    .rows()
                    .into_iter()
                    .zip(y.rows())
                    .map(|(x, y)| x.iter().zip(y).map(|(a, b)| (a - b) * (a - b)).sum::<f32>() / width)
                    .collect())
            })?;
            out.extend(scores.into_iter().map(|e| e as f32));
        }
        Ok(out)
    }

    /// Reconstruction errors of raw `(dx, dv, dy, da)` samples (ONNX Runtime).
    pub fn errors(&self, samples: &[Sample]) -> Result<Vec<f32>, OrtError> {
        self.errors_by(samples, |rows| self.mlp.run(rows))
    }

    /// The same through `nn::Mlp`: the same bits on every CPU.
    pub fn errors_native(&self, samples: &[Sample]) -> Vec<f32> {
        self.errors_by(samples, |rows| Ok(self.native.forward(rows))).expect("the native network does not fail")
    }

    /// The verdicts of `errors`.
    fn labelled(&self, errors: Vec<f32>) -> Vec<Classification> {
        errors
            .into_iter()
            .map(|error| Classification {
                error,
                label: if error > self.threshold { ComfortLabel::Outlier } else { ComfortLabel::Target },
            })
            .collect()
    }

    /// Classifies raw `(dx, dv, dy, da)` samples (ONNX Runtime: the service's answers).
    pub fn classify(&self, samples: &[Sample]) -> Result<Vec<Classification>, OrtError> {
        Ok(self.labelled(self.errors(samples)?))
    }

    /// Classifies through `nn::Mlp` (the comfort map's, an artifact's: the same on every CPU).
    pub fn classify_native(&self, samples: &[Sample]) -> Vec<Classification> {
        self.labelled(self.errors_native(samples))
    }

    /// The comfort map on `grid` of `model`'s game (docs/model.md section 3): a node is
    /// uncomfortable when its relative state `(dx, dv, dy)` lies in the interaction `zone`
    /// and the classifier says `outlier` for at least half of `da_samples` cyclist
    /// accelerations spanning the nominal range; there the cyclist gets the `startled` box,
    /// everywhere else `nominal`. Each distinct relative state is classified once (in the game
    /// with speed many nodes share one: `dv = v_c - v`).
    pub fn comfort_field(
        &self,
        grid: &Grid,
        model: &Model,
        nominal: InputBox,
        startled: InputBox,
        da_samples: usize,
        zone: &Region,
    ) -> Result<DisturbanceField, OrtError> {
        let (lo, hi) = (nominal.accel.lo, nominal.accel.hi);
        let das: Vec<f32> = (0..da_samples)
            .map(|m| if da_samples == 1 { (lo + hi) / 2.0 } else { lo + (hi - lo) * m as f64 / (da_samples - 1) as f64 } as f32)
            .collect();
        let dim = grid.dim();
        // The distinct relative states in the zone, in the order of their first node.
        let mut states: Vec<[f32; 3]> = Vec::new();
        let mut seen: std::collections::HashMap<[u32; 3], usize> = std::collections::HashMap::new();
        let which: Vec<Option<usize>> = grid
            .nodes()
            .map(|n| {
                let r = model.relative(&grid.state(&n)[..dim]);
                zone.contains(r).then(|| {
                    let s = r.map(|x| x as f32);
                    *seen.entry(s.map(f32::to_bits)).or_insert_with(|| {
                        states.push(s);
                        states.len() - 1
                    })
                })
            })
            .collect();
        let mut startled_state = vec![false; states.len()];
        for (chunk, verdicts_out) in
            states.chunks(4096 / da_samples.max(1)).zip(startled_state.chunks_mut(4096 / da_samples.max(1)))
        {
            let rows: Vec<Sample> =
                chunk.iter().flat_map(|s| das.iter().map(move |&da| [s[0], s[1], s[2], da])).collect();
            let labels = self.classify_native(&rows);
            for (out, verdicts) in verdicts_out.iter_mut().zip(labels.chunks(da_samples)) {
                let outliers = verdicts.iter().filter(|c| c.label == ComfortLabel::Outlier).count();
                *out = 2 * outliers >= da_samples;
            }
        }
        let values: Vec<u8> = which.iter().map(|w| u8::from(w.is_some_and(|k| startled_state[k]))).collect();
        let index = ArrayD::from_shape_vec(IxDyn(&grid.shape()), values).expect("one box per node");
        Ok(DisturbanceField::PerNode { boxes: vec![nominal, startled], index })
    }
}
