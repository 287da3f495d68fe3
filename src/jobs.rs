//! Jobs as the domain sees them (docs/architecture.md, "Jobs"): what a job does
//! ([`JobSpec`]), its kinds and their registry ([`KINDS`], read by metrics, the API's
//! validation and the runner), its states, and how a replica claims and holds one. The store
//! (`store::jobs`) only persists them.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::reach::ValueFunctionName;

/// What a job does, as submitted through the API and kept in the store (the `kind` column
/// and the other fields as the `parameters` JSON).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
#[schema(as = JobRequest, example = json!({"kind": "evaluate"}))]
pub enum JobSpec {
    /// Table I on the held-out test events (human, fisac19, ours, ours + filter), stored as
    /// an evaluation run; `GET /v1/jobs/{id}/results` gives the table and per-event rows.
    Evaluate {
        /// The value function listed first (default: `evaluation.scored_by`); every configured
        /// one scores every row.
        #[serde(default)]
        #[schema(example = "comfort")]
        scored_by: Option<ValueFunctionName>,
    },
    /// Import the SPMD tables in a directory on the server, below one of the configured
    /// import roots (`service.import_roots`).
    ImportSpmd {
        /// Directory holding DataFrontTargets, DataWsu and DataLane.
        #[schema(min_length = 1, max_length = 4096)]
        dir: String,
    },
}

impl JobSpec {
    /// Its kind.
    pub fn kind(&self) -> JobKind {
        match self {
            Self::Evaluate { .. } => JobKind::Evaluate,
            Self::ImportSpmd { .. } => JobKind::ImportSpmd,
        }
    }

    /// Its fields other than the kind, as stored in `parameters`.
    pub fn parameters(&self) -> serde_json::Value {
        let mut v = serde_json::to_value(self).expect("a job spec serialises");
        v.as_object_mut().map(|o| o.remove("kind"));
        v
    }

    /// From the `kind` column and the `parameters` JSON (what the store keeps); the error
    /// says what is wrong.
    pub fn from_columns(kind: &str, parameters: &str) -> Result<Self, String> {
        let bad = |e: String| format!("job of kind `{kind}` with parameters {parameters}: {e}");
        let mut v: serde_json::Value = serde_json::from_str(parameters).map_err(|e| bad(e.to_string()))?;
        let o = v.as_object_mut().ok_or_else(|| bad("not an object".into()))?;
        o.insert("kind".into(), kind.into());
        serde_json::from_value(v).map_err(|e| bad(e.to_string()))
    }
}

/// The kinds of job.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum JobKind {
    /// Table I on the test events.
    Evaluate,
    /// An SPMD import.
    ImportSpmd,
}

impl JobKind {
    /// Every kind (what metrics show from the start and the API accepts).
    pub const ALL: [Self; 2] = [Self::Evaluate, Self::ImportSpmd];

    /// What the service knows of the kind: its entry in [`KINDS`].
    pub fn info(self) -> &'static KindInfo {
        KINDS.iter().find(|k| k.kind == self).expect("every kind has an entry")
    }

    /// The name in the store, the API and metrics.
    pub fn as_str(self) -> &'static str {
        self.info().name
    }
}

/// One kind of job, as the store, the API, metrics and the runner see it.
#[derive(Clone, Copy, Debug)]
pub struct KindInfo {
    /// The kind.
    pub kind: JobKind,
    /// Its name in the store, the API and metrics.
    pub name: &'static str,
    /// Whether it runs with the artifacts of the replica it was submitted to (on a shared
    /// store, only replicas serving that artifact set claim it).
    pub pinned_to_artifact_set: bool,
    /// Whether `GET /v1/jobs/{id}/results` answers for it (a Table I and its rows).
    pub has_results: bool,
}

/// The registry of job kinds: a new kind is one entry here, one variant of [`JobSpec`] and
/// [`JobKind`], and its body in the runner (docs/architecture.md, "Where a change goes").
pub static KINDS: [KindInfo; 2] = [
    KindInfo { kind: JobKind::Evaluate, name: "evaluate", pinned_to_artifact_set: true, has_results: true },
    KindInfo { kind: JobKind::ImportSpmd, name: "import-spmd", pinned_to_artifact_set: false, has_results: false },
];

/// The states of a job.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum JobState {
    /// Waiting to run.
    Enqueued,
    /// Running.
    Processing,
    /// Finished with a result.
    Succeeded,
    /// Finished with an error (see the message).
    Failed,
    /// Stopped on request.
    Canceled,
    /// Left running by a process that died (queued again at the next start).
    Interrupted,
}

impl JobState {
    /// Every state.
    pub const ALL: [Self; 6] =
        [Self::Enqueued, Self::Processing, Self::Succeeded, Self::Failed, Self::Canceled, Self::Interrupted];

    /// The name in the store, the API and metrics.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Enqueued => "enqueued",
            Self::Processing => "processing",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
            Self::Canceled => "canceled",
            Self::Interrupted => "interrupted",
        }
    }

    /// Whether the job has ended.
    pub fn is_finished(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Canceled)
    }

    /// The state of a stored name.
    pub fn parse(s: &str) -> Result<Self, String> {
        Self::ALL.into_iter().find(|j| j.as_str() == s).ok_or_else(|| format!("job state `{s}`"))
    }
}

/// A job.
#[derive(Clone, Debug, PartialEq)]
pub struct Job {
    /// Job id (UUID).
    pub id: String,
    /// What it does.
    pub spec: JobSpec,
    /// Where it is.
    pub state: JobState,
    /// Progress in [0, 1].
    pub progress: f64,
    /// The latest message (progress step, error, reason).
    pub message: Option<String>,
    /// Whether cancellation was asked for.
    pub cancel_requested: bool,
    /// The replica that holds (or last held) it.
    pub replica: Option<String>,
    /// The artifact set it must run with (evaluations: the submitting replica's).
    pub artifact_set: Option<String>,
    /// How many times it was claimed.
    pub attempts: i64,
    /// The result of a succeeded job.
    pub result: Option<serde_json::Value>,
    /// Submission time.
    pub created_at: String,
    /// Start of the (latest) run.
    pub started_at: Option<String>,
    /// End.
    pub finished_at: Option<String>,
}

impl Job {
    /// Its fields other than the kind (what `parameters` shows).
    pub fn parameters(&self) -> serde_json::Value {
        self.spec.parameters()
    }
}

/// Claims of one job after which a job whose replica stopped again is failed.
pub const MAX_ATTEMPTS: i64 = 3;

/// Who claims, with what, for how long.
#[derive(Clone, Copy, Debug)]
pub struct Claimant<'a> {
    /// The replica.
    pub replica: &'a str,
    /// The artifact set it serves: on a shared (PostgreSQL) store it takes only jobs for that
    /// set (or for any).
    pub artifact_set: &'a str,
    /// How long a claim or renewal holds [s].
    pub lease_s: f64,
}

/// Where a running job stands for the replica that runs it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Standing {
    /// Still its own; go on.
    Held,
    /// Its own, and someone asked to cancel it (on any replica).
    CancelRequested,
    /// No longer its own: the lease expired and another replica took the job. Stop, and
    /// record nothing.
    Lost,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_has_one_entry_named_as_the_api_spells_it() {
        for kind in JobKind::ALL {
            assert_eq!(KINDS.iter().filter(|k| k.kind == kind).count(), 1, "{kind:?}");
            // The registry's name is the one the API and the store read and write.
            assert_eq!(serde_json::to_value(kind).unwrap(), kind.as_str());
        }
        assert_eq!(KINDS.len(), JobKind::ALL.len());
        let spec = JobSpec::from_columns("import-spmd", r#"{"dir": "data/x"}"#).unwrap();
        assert_eq!(spec.kind(), JobKind::ImportSpmd);
        assert!(JobSpec::from_columns("import-spmd", "[1]").unwrap_err().contains("not an object"));
    }
}
