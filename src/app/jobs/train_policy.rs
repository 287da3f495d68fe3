//! The `train-policy` kind: one DQN run, after the value function it is rewarded with, made
//! by the training body ([`super::training::policy`]).

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::kinds::Kind;
use super::{JobEnv, MAX_BUDGET, TrainingWork, configured, fits, needs_comfort};
use crate::config::Config;
use crate::jobs::runner::{Lease, Outcome};
use crate::jobs::{Job, NamedConfiguration};
use crate::nav::PolicyName;

/// One DQN training run, kept if up to date; its value function must exist.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TrainPolicy {
    /// Which policy (its reward's value function).
    pub policy: PolicyName,
    /// The run's seed.
    #[serde(deserialize_with = "crate::app::jobs::fields::whole::one")]
    #[schema(minimum = 0)]
    pub seed: u64,
    /// Environment steps (default: `dqn.max_steps`); a budget is part of the run's
    /// configuration.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "crate::app::jobs::fields::whole::optional"
    )]
    #[schema(minimum = 1, maximum = 100_000_000)]
    pub budget: Option<u64>,
    /// Configuration overrides (default: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub configuration: Option<NamedConfiguration>,
}

impl Kind for TrainPolicy {
    const NAME: &'static str = "train-policy";

    fn check(&self, base: &Config) -> Result<(), (&'static str, String)> {
        if self.budget.is_some_and(|b| !(1..=MAX_BUDGET).contains(&b)) {
            return Err(("budget", format!("must be in [1, {MAX_BUDGET}] environment steps")));
        }
        let (config, _) =
            configured(base, self.configuration.as_ref(), self.budget).map_err(|e| ("configuration", e))?;
        if self.policy == PolicyName::Ours {
            needs_comfort(&config, "the ours policy").map_err(|e| ("policy", e))?;
        }
        fits(base, &config, TrainingWork::Policy(self.policy, 0), "configuration")
    }

    async fn run(self, env: Arc<JobEnv>, lease: Lease, _job: Job) -> Outcome {
        let Self { policy, seed, budget, configuration } = self;
        super::training::policy(&env, &lease, policy, seed, budget, configuration.as_ref()).await
    }
}
