//! Policies: the two trained navigation policies and the Q-function interface shared by the
//! trained network and its ONNX export (serving and evaluation).

use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};

use super::env::OBSERVATION;
use crate::nn::Mlp;
use crate::onnx::OnnxMlp;
use crate::reach::ValueFunctionName;

/// The trained policies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyName {
    /// DQN rewarded with `V_nominal` (the paper's baseline, Fisac '19).
    Fisac19,
    /// DQN rewarded with `V_comfort` (the paper's framework).
    Ours,
}

impl PolicyName {
    /// Both, in the paper's order.
    pub const ALL: [PolicyName; 2] = [Self::Fisac19, Self::Ours];

    /// The name in file names and APIs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Fisac19 => "fisac19",
            Self::Ours => "ours",
        }
    }

    /// The value function of its reward (and of its safety filter).
    pub fn value_function(self) -> ValueFunctionName {
        match self {
            Self::Fisac19 => ValueFunctionName::Nominal,
            Self::Ours => ValueFunctionName::Comfort,
        }
    }
}

/// One trained network: a policy and the seed of its training run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct PolicyId {
    /// The policy.
    pub name: PolicyName,
    /// The seed of the run.
    pub seed: u64,
}

/// The seeds of a policy's training runs: `dqn.seeds` of them from `dqn.seed` on.
pub fn training_seeds(dqn: &super::settings::DqnConfig) -> impl Iterator<Item = u64> + use<> {
    let first = dqn.seed;
    (0..dqn.seeds as u64).map(move |k| first + k)
}

/// Anything that gives Q-values for a batch of normalised observations.
pub trait QFunction: Sync {
    /// `[n, actions]` Q-values of `[n, OBSERVATION]` observations.
    fn q_values(&self, observations: ArrayView2<'_, f32>) -> anyhow::Result<Array2<f32>>;
}

impl QFunction for Mlp {
    fn q_values(&self, observations: ArrayView2<'_, f32>) -> anyhow::Result<Array2<f32>> {
        anyhow::ensure!(observations.ncols() == OBSERVATION, "observations must have {OBSERVATION} columns");
        Ok(self.forward(observations))
    }
}

impl QFunction for OnnxMlp {
    fn q_values(&self, observations: ArrayView2<'_, f32>) -> anyhow::Result<Array2<f32>> {
        Ok(self.run(observations)?)
    }
}

/// The index of the largest Q-value (the first of ties).
pub fn greedy(q: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in q.iter().enumerate() {
        if v > q[best] {
            best = i;
        }
    }
    best
}
