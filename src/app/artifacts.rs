//! The whole verified artifact set of a configuration: value functions, the comfort model
//! (when the map is learned) and every trained policy run, loaded once for the service and
//! the evaluation alike.

use anyhow::{Context, Result};

use super::ValueFunctions;
use crate::artifact::policy_artifact::{LoadedPolicy, load_policy};
use crate::artifact::{self, ComfortModelMeta};
use crate::comfort::ComfortMapSource;
use crate::comfort::ComfortModel;
use crate::config::Config;
use crate::nav::{OBSERVATION, PolicyId, PolicyName, training_seeds};
use crate::reach::ValueFunctionName;

/// What `cyclesafe precompute` made for a configuration, each part checked against its
/// sidecar, hash and configuration, and against each other.
pub struct Artifacts {
    /// The value functions.
    pub values: ValueFunctions,
    /// The comfort model, when `comfort.map = "learned"`.
    pub comfort_model: Option<(ComfortModel, ComfortModelMeta)>,
    /// Every configured seed of each policy whose value function is configured.
    pub policies: Vec<LoadedPolicy>,
}

/// A part of the configured set that a partial set lacks (docs/architecture.md, "While the
/// set is computed"): its artifact name and why it is not there.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct MissingPart {
    /// The artifact's name (`comfort_model`, `value_comfort`, `policy_ours_seed21`, ...).
    pub name: String,
    /// Why it is not served: not computed yet, or what is wrong with the file there.
    pub why: String,
}

/// Why a part could not be had, as [`MissingPart::why`] says it.
fn why(e: &anyhow::Error) -> String {
    match e.downcast_ref::<artifact::ArtifactError>() {
        Some(artifact::ArtifactError::Missing { .. }) => "not computed yet".into(),
        _ => format!("{e:#}"),
    }
}

/// Which artifacts a process serves: each artifact's name and file hash, and one hash over
/// them all. Replicas that share a store compare these; jobs and evaluation runs record it.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct ArtifactSet {
    /// sha256 over the `name sha256` lines of every artifact, in name order.
    pub id: String,
    /// Each artifact's name and the sha256 of its file, in name order.
    pub parts: Vec<(String, String)>,
}

impl ArtifactSet {
    /// The set of these named hashes.
    pub fn of(mut parts: Vec<(String, String)>) -> Self {
        use sha2::{Digest, Sha256};
        parts.sort();
        let mut h = Sha256::new();
        for (name, sha) in &parts {
            h.update(format!("{name} {sha}\n").as_bytes());
        }
        Self { id: format!("{:x}", h.finalize()), parts }
    }
}

impl Artifacts {
    /// The set these artifacts make.
    pub fn set(&self) -> ArtifactSet {
        let mut parts: Vec<(String, String)> = Vec::new();
        for v in self.values.iter() {
            let name = artifact::value_part(v.meta.name);
            if let Some(sha) = &v.meta.cyclist_npy_sha256 {
                parts.push((format!("{name}_cyclist"), sha.clone()));
            }
            parts.push((name, v.meta.npy_sha256.clone()));
        }
        if let Some((_, meta)) = &self.comfort_model {
            parts.push(("comfort_model".into(), meta.onnx_sha256.clone()));
        }
        for p in &self.policies {
            let id = PolicyId { name: p.meta.name, seed: p.meta.seed };
            parts.push((crate::artifact::policy_artifact::policy_part(id), p.meta.onnx_sha256.clone()));
        }
        ArtifactSet::of(parts)
    }

    /// Loads everything the configuration calls for. With `fingerprint`, every policy must
    /// have been trained on the splits of that fingerprint (the store's current ones), so
    /// that no policy is scored on events it may have seen. A missing, corrupt or mismatched
    /// artifact is an error that says how to fix it.
    pub fn load(config: &Config, fingerprint: Option<&str>) -> Result<Self> {
        let seeds: Vec<u64> = training_seeds(&config.dqn).collect();
        Self::load_runs(config, fingerprint, &PolicyName::ALL, &seeds)
    }

    /// [`Artifacts::load`] with the runs of `names` and `seeds` instead of the configured ones
    /// (a sweep's).
    pub fn load_runs(config: &Config, fingerprint: Option<&str>, names: &[PolicyName], seeds: &[u64]) -> Result<Self> {
        let dir = config.artifacts_dir();
        let values = ValueFunctions::load(config)?;
        let comfort_model = if config.comfort.map == ComfortMapSource::Learned {
            let (model, meta) = artifact::load_comfort_model(dir, config).context("loading the comfort model")?;
            if let Some(c) = &values.comfort {
                anyhow::ensure!(
                    c.meta.comfort_model_sha256.as_deref() == Some(meta.onnx_sha256.as_str()),
                    "the comfort value function was made with another comfort model; run `cyclesafe precompute`"
                );
            }
            Some((model, meta))
        } else {
            None
        };
        let mut policies = Vec::new();
        for &name in names {
            let Some(value) = values.get(name.value_function()) else { continue };
            for &seed in seeds {
                let policy = load_policy(dir, PolicyId { name, seed }, config, &value.meta.npy_sha256, fingerprint)
                    .with_context(|| format!("loading the {} policy, seed {seed}", name.as_str()))?;
                policies.push(policy);
            }
        }
        Ok(Self { values, comfort_model, policies })
    }

    /// What of the configured set the live folder holds, for a server that starts before the
    /// rest is computed: the nominal value function, which must be there (an error that says
    /// how to make it otherwise), and every other part that is present, intact and made with
    /// this configuration and with the parts it was made from; each part that is not is
    /// listed with why. Whatever it loads is checked as [`Artifacts::load`] checks it.
    pub fn load_available(config: &Config) -> Result<(Self, Vec<MissingPart>)> {
        let dir = config.artifacts_dir();
        let mut missing = Vec::new();
        let mut lacks = |name: String, e: &anyhow::Error| missing.push(MissingPart { name, why: why(e) });
        let nominal = super::LoadedValue::load(config, ValueFunctionName::Nominal).context(
            "a server needs the nominal value function at least; run `cyclesafe precompute --nominal-only` (or `precompute`)",
        )?;
        let mut values = ValueFunctions { nominal, comfort: None };
        let mut comfort_model = None;
        let comfort_value = match config.comfort.map {
            ComfortMapSource::None => None,
            ComfortMapSource::Boxes => Some(super::LoadedValue::load(config, ValueFunctionName::Comfort)),
            ComfortMapSource::Learned => {
                match artifact::load_comfort_model(dir, config).context("loading the comfort model") {
                    Ok(loaded) => comfort_model = Some(loaded),
                    Err(e) => lacks("comfort_model".into(), &e),
                }
                let value = super::LoadedValue::load(config, ValueFunctionName::Comfort);
                Some(value.and_then(|v| match &comfort_model {
                    Some((_, meta)) if v.meta.comfort_model_sha256.as_deref() == Some(meta.onnx_sha256.as_str()) => {
                        Ok(v)
                    }
                    Some(_) => anyhow::bail!("it was made with another comfort model"),
                    None => anyhow::bail!("it cannot be checked without the comfort model it was made with"),
                }))
            }
        };
        match comfort_value {
            Some(Ok(v)) => values.comfort = Some(v),
            Some(Err(e)) => lacks(artifact::value_part(ValueFunctionName::Comfort), &e),
            None => {}
        }
        let mut policies = Vec::new();
        for name in super::configured::served_policies(config) {
            for seed in training_seeds(&config.dqn) {
                let id = PolicyId { name, seed };
                let part = crate::artifact::policy_artifact::policy_part(id);
                let Some(value) = values.get(name.value_function()) else {
                    let e = anyhow::anyhow!("it needs the {} value function", name.value_function().as_str());
                    lacks(part, &e);
                    continue;
                };
                match load_policy(dir, id, config, &value.meta.npy_sha256, None) {
                    Ok(policy) => policies.push(policy),
                    Err(e) => lacks(part, &e.into()),
                }
            }
        }
        Ok((Self { values, comfort_model, policies }, missing))
    }

    /// Runs every ONNX Runtime session once, so that the first request pays no set-up.
    pub fn warm(&self) -> Result<()> {
        if let Some((model, _)) = &self.comfort_model {
            model.classify(&[[10.0, -2.0, 1.0, 0.0]]).context("warming the comfort model")?;
        }
        for p in &self.policies {
            p.q.run(ndarray::Array2::<f32>::zeros((1, OBSERVATION)).view()).context("warming a policy")?;
        }
        Ok(())
    }
}
