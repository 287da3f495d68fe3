//! What the command line reads from the store and the artifacts: the splits, their
//! fingerprint, the scenarios of stored events and the trained policy runs.

use anyhow::Result;

use crate::artifact::policy_artifact::{self, PolicyMeta, read_policy_meta};
use crate::artifact::{self};
use crate::config::Config;
use crate::nav::{NavSettings, PolicyId, PolicyName, Scenario, training_seeds};
use crate::store::events::{self, StoredEvent};
use crate::store::splits::Split;

/// sha256 over the splits' natural keys: which events a model was trained on.
pub fn fingerprint(splits: &[Vec<StoredEvent>; 3]) -> String {
    let names = [Split::Train, Split::Validation, Split::Test];
    events::split_fingerprint(names.iter().zip(splits).flat_map(|(s, v)| v.iter().map(|e| (*s, &e.event))))
}

/// Scenarios of stored events (events with fewer than two samples are skipped).
pub fn scenarios(events: &[StoredEvent], nav: &NavSettings) -> Vec<Scenario> {
    crate::nav::env::scenarios(events.iter().map(|e| (&e.event, e.id)), nav)
}

/// The sha256 of the `.npy` file of the value function a policy is rewarded with.
pub fn value_sha(config: &Config, name: PolicyName) -> Result<String> {
    Ok(artifact::read_meta(config.artifacts_dir(), name.value_function())?.npy_sha256)
}

/// The seed of `name`'s run with the best validation return among the configured seeds whose
/// sidecars can be read (the rule the service uses by default, [`policy_artifact::best_run`]).
pub fn best_seed(config: &Config, name: PolicyName) -> Option<u64> {
    let metas: Vec<PolicyMeta> = training_seeds(&config.dqn)
        .filter_map(|seed| read_policy_meta(config.artifacts_dir(), PolicyId { name, seed }).ok())
        .collect();
    policy_artifact::best_run(&metas).map(|m| m.seed)
}
