//! The `solve-value` kind: one value function, and what it needs (the nominal one and, for a
//! learned comfort map, the comfort model), made by the training body
//! ([`super::training::values`]).

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::kinds::Kind;
use super::{JobEnv, TrainingWork, configured, fits, needs_comfort};
use crate::app::precompute::Upto;
use crate::config::Config;
use crate::jobs::runner::{Lease, Outcome};
use crate::jobs::{Job, NamedConfiguration};
use crate::reach::ValueFunctionName;

/// Solve one value function (and what it needs: the nominal one and, for a learned
/// comfort map, the comfort model), kept if up to date.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SolveValue {
    /// Which.
    pub function: ValueFunctionName,
    /// Configuration overrides (default: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub configuration: Option<NamedConfiguration>,
}

impl Kind for SolveValue {
    const NAME: &'static str = "solve-value";

    fn check(&self, base: &Config) -> Result<(), (&'static str, String)> {
        let (config, _) = configured(base, self.configuration.as_ref(), None).map_err(|e| ("configuration", e))?;
        if self.function == ValueFunctionName::Comfort {
            needs_comfort(&config, "solving it").map_err(|e| ("function", e))?;
        }
        fits(base, &config, TrainingWork::Values(Upto::of(self.function)), "configuration")
    }

    async fn run(self, env: Arc<JobEnv>, lease: Lease, _job: Job) -> Outcome {
        super::training::values(&env, &lease, Upto::of(self.function), self.configuration.as_ref()).await
    }
}
