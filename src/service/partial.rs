//! While the set is computed (docs/architecture.md, "While the set is computed"): a server
//! that starts before the configured set is complete serves what it has (the nominal value
//! function at least). What needs a missing part answers 503 with `Retry-After`, naming the
//! part and the jobs that make it; `/readyz` and `/v1/artifact-sets` list both; and the
//! follower (`reload.rs`) switches to the complete set once a sweep publishes it.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::ApiError;
use super::state::{AppState, ServedSet};
use crate::app::LoadedValue;
use crate::app::jobs::{JobSpec, makes_live_artifacts};
use crate::artifact::short;
use crate::reach::ValueFunctionName;
use crate::store::{Store, StoreError, jobs};

/// Seconds a client is told to wait (`Retry-After`) for a part that is not served yet.
pub const PARTIAL_RETRY_AFTER_S: u64 = 10;

/// A queued or running job that makes parts of the live set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Computing {
    /// The job's id.
    pub id: String,
    /// Its kind (`sweep`, `solve-value`, `train-policy`, ...).
    pub kind: String,
    /// `enqueued`, `processing` or `interrupted`.
    pub state: String,
    /// Its progress in [0, 1].
    pub progress: f64,
    /// Its latest message.
    pub message: Option<String>,
}

/// The kinds whose jobs make artifacts.
const MAKERS: [&str; 4] = ["sweep", "solve-value", "train-comfort", "train-policy"];

/// The jobs of the store that make parts of the live set (of the process's own
/// configuration, not on a budget), queued or running, sweeps first.
pub async fn computing_now(store: &Store) -> Result<Vec<Computing>, StoreError> {
    let mut out = Vec::new();
    for kind in MAKERS {
        for job in jobs::active_of_kind(store, kind).await? {
            if JobSpec::of(&job).is_ok_and(|spec| makes_live_artifacts(&spec)) {
                out.push(Computing {
                    id: job.id,
                    kind: job.kind,
                    state: job.state.as_str().to_owned(),
                    progress: job.progress,
                    message: job.message,
                });
            }
        }
    }
    Ok(out)
}

/// What is computing, in words.
pub fn describe(computing: &[Computing]) -> String {
    if computing.is_empty() {
        return "nothing is computing them: `cyclesafe precompute --jobs` queues the jobs that make them (run by a \
                server or worker of this store), or `cyclesafe precompute` makes them here and publishes the set"
            .into();
    }
    let jobs: Vec<String> = computing
        .iter()
        .map(|c| {
            let message = c.message.as_deref().map_or(String::new(), |m| format!(": {m}"));
            format!("{} {} ({}, {:.0} %{message})", c.kind, c.id, c.state, 100.0 * c.progress)
        })
        .collect();
    format!("computing: {}", jobs.join("; "))
}

/// What `served` lacks, in words: the parts and why.
pub fn describe_missing(served: &ServedSet) -> String {
    let parts: Vec<String> = served.missing.iter().map(|m| format!("{} ({})", m.name, m.why)).collect();
    format!("artifact set {} lacks {} part(s): {}", short(&served.set.id), served.missing.len(), parts.join(", "))
}

impl AppState {
    /// The answer for a request that needs `what` (`the comfort model`), which the served set
    /// lacks: 503 with `Retry-After`, the missing parts and the jobs that make them.
    pub fn not_served_yet(&self, served: &ServedSet, what: &str) -> ApiError {
        let computing = self.computing.load();
        ApiError::unavailable(format!(
            "{what} is not served yet: {}; {}. The server switches to the complete set when it is published; \
             GET /readyz says how far it is",
            describe_missing(served),
            describe(&computing)
        ))
        .retry_after(PARTIAL_RETRY_AFTER_S)
    }

    /// The value function `name` of `served`: 503 while the served set lacks it, the error
    /// of `unconfigured` when the configuration has none.
    pub fn served_value<'s>(
        &self,
        served: &'s ServedSet,
        name: ValueFunctionName,
        unconfigured: impl FnOnce() -> ApiError,
    ) -> Result<&'s LoadedValue, ApiError> {
        served.models.value(name).ok_or_else(|| {
            if served.lacks(&crate::artifact::value_part(name)) {
                self.not_served_yet(served, &format!("the {} value function", name.as_str()))
            } else {
                unconfigured()
            }
        })
    }

    /// Looks again at what is computing the parts the served set lacks.
    pub async fn refresh_computing(&self) {
        match computing_now(&self.store).await {
            Ok(now) => self.computing.store(std::sync::Arc::new(now)),
            Err(e) => tracing::warn!("cannot read the jobs that make the missing artifacts: {e}"),
        }
    }
}
