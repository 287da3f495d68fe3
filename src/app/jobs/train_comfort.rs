//! The `train-comfort` kind: the comfort model, and the nominal value function it needs,
//! made by the training body ([`super::training::values`]).

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::kinds::Kind;
use super::{JobEnv, TrainingWork, configured, fits};
use crate::app::precompute::Upto;
use crate::comfort::ComfortMapSource;
use crate::config::Config;
use crate::jobs::runner::{Lease, Outcome};
use crate::jobs::{Job, NamedConfiguration};

/// Train the comfort model (and the nominal value function it needs), kept if up to date.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TrainComfort {
    /// Configuration overrides (default: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub configuration: Option<NamedConfiguration>,
}

impl Kind for TrainComfort {
    const NAME: &'static str = "train-comfort";

    fn check(&self, base: &Config) -> Result<(), (&'static str, String)> {
        let (config, _) = configured(base, self.configuration.as_ref(), None).map_err(|e| ("configuration", e))?;
        if config.comfort.map != ComfortMapSource::Learned {
            return Err(("configuration", "the comfort model is trained only when comfort.map is \"learned\"".into()));
        }
        fits(base, &config, TrainingWork::Values(Upto::ComfortModel), "configuration")
    }

    async fn run(self, env: Arc<JobEnv>, lease: Lease, _job: Job) -> Outcome {
        super::training::values(&env, &lease, Upto::ComfortModel, self.configuration.as_ref()).await
    }
}
