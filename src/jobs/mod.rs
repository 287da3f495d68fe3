//! Jobs (docs/architecture.md, "Jobs"): what a job does ([`JobSpec`]), its kinds and their
//! registry ([`KINDS`], read by metrics, the API's validation and the runner), its states,
//! how a process claims and holds one, and the runner ([`runner`]) that does so. The store
//! (`store::jobs`) only persists them; the bodies are in `app::jobs`.

pub mod runner;

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::nav::PolicyName;
use crate::reach::ValueFunctionName;

/// A named set of configuration overrides: the keys `--set` takes, with their values (a
/// sweep's configuration, which its children carry). Its artifacts have a folder of their
/// own, named by a hash of the overrides.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NamedConfiguration {
    /// Its name in the sweep (`default` for no overrides).
    #[schema(example = "lateral-2.0")]
    pub name: String,
    /// Configuration keys and values, as `--set KEY=VALUE` takes them.
    #[schema(value_type = Object, example = json!({"dynamics.cyclist_startled.lateral_velocity": [-2.0, 2.0]}))]
    pub set: BTreeMap<String, serde_json::Value>,
}

impl NamedConfiguration {
    /// The overrides as `--set` arguments (`KEY=VALUE`, the value as TOML).
    pub fn overrides(&self) -> Vec<String> {
        self.set.iter().map(|(k, v)| format!("{k}={}", toml_literal(v))).collect()
    }

    /// Whether it changes nothing.
    pub fn is_default(&self) -> bool {
        self.set.is_empty()
    }
}

/// A JSON value as a TOML literal (what `--set` parses).
/// Configuration keys and values, as `--set KEY=VALUE` takes them (the schema of one
/// configuration of a sweep).
#[derive(ToSchema)]
#[schema(value_type = Object, example = json!({"dynamics.cyclist_startled.lateral_velocity": [-2.0, 2.0]}))]
pub struct Settings(pub BTreeMap<String, serde_json::Value>);

/// Users' policies of an evaluation: name -> ONNX file below an import root (the schema of
/// its `policies`; at least one when given).
#[derive(ToSchema)]
#[schema(example = json!({"mine": "policies/mine.onnx"}))]
pub struct PolicyFiles(pub BTreeMap<String, String>);

/// Named configurations of a sweep (the schema of its `configurations`).
#[derive(ToSchema)]
pub struct Configurations(pub BTreeMap<String, Settings>);

fn toml_literal(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Array(items) => {
            format!("[{}]", items.iter().map(toml_literal).collect::<Vec<_>>().join(", "))
        }
        serde_json::Value::Object(o) => format!(
            "{{ {} }}",
            o.iter().map(|(k, v)| format!("{k:?} = {}", toml_literal(v))).collect::<Vec<_>>().join(", ")
        ),
        // Numbers, booleans and strings are spelled alike (JSON strings are TOML basic strings).
        other => other.to_string(),
    }
}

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
        /// Score exactly the runs of this sweep job (its policies and seeds, per
        /// configuration) instead of the artifacts the replica serves (not with `policies`).
        #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "present::string")]
        #[schema(value_type = String, format = Uuid)]
        sweep: Option<String>,
        /// Also score users' policies (not with `sweep`; at most 8): name -> ONNX file on the
        /// server below one of the import roots (`service.import_roots`; a relative path is
        /// taken relative to each root), with input `observation` `[batch, 7]` and output
        /// `[batch, 35]` with the default actions (a score per action). Each gets a row of
        /// Table I and its differences against human, fisac19 and ours.
        #[serde(default, skip_serializing_if = "BTreeMap::is_empty", deserialize_with = "present::policies")]
        #[schema(value_type = PolicyFiles)]
        policies: BTreeMap<String, String>,
    },
    /// Import the SPMD tables in a directory on the server, below one of the configured
    /// import roots (`service.import_roots`).
    ImportSpmd {
        /// Directory holding DataFrontTargets, DataWsu and DataLane.
        #[schema(min_length = 1, max_length = 4096)]
        dir: String,
    },
    /// Solve one value function (and what it needs: the nominal one and, for a learned
    /// comfort map, the comfort model), kept if up to date.
    SolveValue {
        /// Which.
        function: ValueFunctionName,
        /// Configuration overrides (default: none).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        configuration: Option<NamedConfiguration>,
    },
    /// Train the comfort model (and the nominal value function it needs), kept if up to date.
    TrainComfort {
        /// Configuration overrides (default: none).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        configuration: Option<NamedConfiguration>,
    },
    /// One DQN training run, kept if up to date; its value function must exist.
    TrainPolicy {
        /// Which policy (its reward's value function).
        policy: PolicyName,
        /// The run's seed.
        #[serde(deserialize_with = "whole::one")]
        #[schema(minimum = 0)]
        seed: u64,
        /// Environment steps (default: `dqn.max_steps`); a budget is part of the run's
        /// configuration.
        #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "whole::optional")]
        #[schema(minimum = 1, maximum = 100_000_000)]
        budget: Option<u64>,
        /// Configuration overrides (default: none).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        configuration: Option<NamedConfiguration>,
    },
    /// A seed sweep: one `train-policy` child per policy, seed and configuration (after the
    /// value functions and comfort model each configuration needs); succeeds when they all
    /// have.
    Sweep {
        /// The policies (one listed twice counts once).
        #[schema(min_items = 1)]
        policies: Vec<PolicyName>,
        /// The seeds of each (one listed twice counts once).
        #[serde(deserialize_with = "whole::many")]
        #[schema(min_items = 1, max_items = 1000)]
        seeds: Vec<u64>,
        /// Named configurations (default: the replica's configuration alone).
        #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
        #[schema(value_type = Configurations)]
        configurations: BTreeMap<String, BTreeMap<String, serde_json::Value>>,
    },
}

/// Fields that, when given, must say something: a `sweep` is a string (not `null`), and
/// `policies` name at least one (leave either out for none), so that the request is one of
/// the schema's two forms of an evaluation.
mod present {
    use std::collections::BTreeMap;

    use serde::{Deserialize, Deserializer, de};

    pub fn string<'de, D: Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
        String::deserialize(d).map(Some)
    }

    pub fn policies<'de, D: Deserializer<'de>>(d: D) -> Result<BTreeMap<String, String>, D::Error> {
        let policies = BTreeMap::<String, String>::deserialize(d)?;
        if policies.is_empty() {
            return Err(de::Error::custom("`policies` names no policy: name at least one, or leave it out"));
        }
        Ok(policies)
    }
}

/// Seeds and budgets as JSON may spell them: `31` or `31.0` (JSON Schema counts both as
/// integers), at most `i64::MAX` (the schema's `int64`).
mod whole {
    use serde::{Deserialize, Deserializer, de};

    fn of<E: de::Error>(n: &serde_json::Number) -> Result<u64, E> {
        let whole = n.as_u64().or_else(|| n.as_f64().filter(|f| *f >= 0.0 && f.fract() == 0.0).map(|f| f as u64));
        whole.filter(|&u| i64::try_from(u).is_ok()).ok_or_else(|| {
            de::Error::custom(format_args!("invalid value: {n}, expected an integer in [0, {}]", i64::MAX))
        })
    }

    pub fn one<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        of(&serde_json::Number::deserialize(d)?)
    }

    pub fn optional<'de, D: Deserializer<'de>>(d: D) -> Result<Option<u64>, D::Error> {
        Option::<serde_json::Number>::deserialize(d)?.as_ref().map(of).transpose()
    }

    pub fn many<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u64>, D::Error> {
        Vec::<serde_json::Number>::deserialize(d)?.iter().map(of).collect()
    }
}

impl JobSpec {
    /// Its kind.
    pub fn kind(&self) -> JobKind {
        match self {
            Self::Evaluate { .. } => JobKind::Evaluate,
            Self::ImportSpmd { .. } => JobKind::ImportSpmd,
            Self::SolveValue { .. } => JobKind::SolveValue,
            Self::TrainComfort { .. } => JobKind::TrainComfort,
            Self::TrainPolicy { .. } => JobKind::TrainPolicy,
            Self::Sweep { .. } => JobKind::Sweep,
        }
    }

    /// The same job with a sweep's repeated policies and seeds counted once (in their first
    /// places).
    pub fn normalized(mut self) -> Self {
        fn once<T: PartialEq + Copy>(v: &mut Vec<T>) {
            let mut seen = Vec::with_capacity(v.len());
            v.retain(|x| {
                if seen.contains(x) {
                    false
                } else {
                    seen.push(*x);
                    true
                }
            });
        }
        if let Self::Sweep { policies, seeds, .. } = &mut self {
            once(policies);
            once(seeds);
        }
        self
    }

    /// Whether it must run with the artifacts of the replica it was submitted to: an
    /// evaluation of what that replica serves (not of a sweep's runs).
    pub fn pinned_to_artifact_set(&self) -> bool {
        self.kind().info().pinned_to_artifact_set && !matches!(self, Self::Evaluate { sweep: Some(_), .. })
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
    /// A value function.
    SolveValue,
    /// The comfort model.
    TrainComfort,
    /// One DQN run.
    TrainPolicy,
    /// A seed sweep (a coordinator of other jobs).
    Sweep,
}

impl JobKind {
    /// Every kind (what metrics show from the start and the API accepts).
    pub const ALL: [Self; 6] =
        [Self::Evaluate, Self::ImportSpmd, Self::SolveValue, Self::TrainComfort, Self::TrainPolicy, Self::Sweep];

    /// The kind of a name.
    pub fn parse(name: &str) -> Result<Self, String> {
        KINDS.iter().find(|k| k.name == name).map(|k| k.kind).ok_or_else(|| {
            format!("unknown job kind `{name}`; known: {}", KINDS.iter().map(|k| k.name).collect::<Vec<_>>().join(", "))
        })
    }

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
    /// Whether it takes one of a runner's CPU slots (a coordinator, waiting on other jobs,
    /// takes none).
    pub uses_cpu: bool,
}

/// The registry of job kinds: a new kind is one entry here, one variant of [`JobSpec`] and
/// [`JobKind`], and its body in `app::jobs` (docs/architecture.md, "Where a change goes").
pub static KINDS: [KindInfo; 6] = [
    KindInfo {
        kind: JobKind::Evaluate,
        name: "evaluate",
        pinned_to_artifact_set: true,
        has_results: true,
        uses_cpu: true,
    },
    KindInfo {
        kind: JobKind::ImportSpmd,
        name: "import-spmd",
        pinned_to_artifact_set: false,
        has_results: false,
        uses_cpu: true,
    },
    KindInfo {
        kind: JobKind::SolveValue,
        name: "solve-value",
        pinned_to_artifact_set: false,
        has_results: false,
        uses_cpu: true,
    },
    KindInfo {
        kind: JobKind::TrainComfort,
        name: "train-comfort",
        pinned_to_artifact_set: false,
        has_results: false,
        uses_cpu: true,
    },
    KindInfo {
        kind: JobKind::TrainPolicy,
        name: "train-policy",
        pinned_to_artifact_set: false,
        has_results: false,
        uses_cpu: true,
    },
    KindInfo {
        kind: JobKind::Sweep,
        name: "sweep",
        pinned_to_artifact_set: false,
        has_results: false,
        uses_cpu: false,
    },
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
    /// The job that enqueued it (a sweep's children).
    pub parent: Option<String>,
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
    /// The kinds it takes (for a claim; renewals ignore it).
    pub kinds: &'a [JobKind],
}

/// Where a running job stands for the replica that runs it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Standing {
    /// Still its own; go on.
    Held,
    /// Its own, and this process is stopping: stop at the next safe point; the job goes
    /// back to the queue.
    Releasing,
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
        assert_eq!(JobKind::parse("train-policy"), Ok(JobKind::TrainPolicy));
        // Integers as JSON Schema counts them (`31.0` too), within the schema's int64.
        let spec: JobSpec =
            serde_json::from_str(r#"{"kind": "sweep", "policies": ["ours"], "seeds": [31.0, 32]}"#).unwrap();
        assert!(matches!(spec, JobSpec::Sweep { ref seeds, .. } if seeds == &[31, 32]));
        let too_big = r#"{"kind": "train-policy", "policy": "ours", "seed": 9223372036854775808}"#;
        assert!(serde_json::from_str::<JobSpec>(too_big).unwrap_err().to_string().contains("expected an integer"));
        let fraction = r#"{"kind": "train-policy", "policy": "ours", "seed": 1, "budget": 2.5}"#;
        assert!(serde_json::from_str::<JobSpec>(fraction).is_err());
        assert!(JobKind::parse("retrain").unwrap_err().contains("known: evaluate, import-spmd"));
        // An evaluation's `sweep` and `policies`, when given, say something: the schema's
        // string and non-empty map, as the server reads them.
        assert!(serde_json::from_str::<JobSpec>(r#"{"kind": "evaluate", "sweep": null}"#).is_err());
        let empty = serde_json::from_str::<JobSpec>(r#"{"kind": "evaluate", "policies": {}}"#).unwrap_err();
        assert!(empty.to_string().contains("names no policy"), "{empty}");
        let plain: JobSpec = serde_json::from_str(r#"{"kind": "evaluate"}"#).unwrap();
        assert!(matches!(plain, JobSpec::Evaluate { sweep: None, ref policies, .. } if policies.is_empty()));
    }

    #[test]
    fn a_configuration_is_handed_on_as_set_arguments_that_parse_back() {
        let set = [
            ("dynamics.cyclist_startled.lateral_velocity".to_owned(), serde_json::json!([-2.0, 2.0])),
            ("comfort.map".to_owned(), serde_json::json!("learned")),
            ("dqn.max_steps".to_owned(), serde_json::json!(1000)),
        ];
        let named = NamedConfiguration { name: "wide".into(), set: set.into_iter().collect() };
        let overrides = named.overrides();
        assert_eq!(
            overrides,
            ["comfort.map=\"learned\"", "dqn.max_steps=1000", "dynamics.cyclist_startled.lateral_velocity=[-2.0, 2.0]"]
        );
        let refs: Vec<&str> = overrides.iter().map(String::as_str).collect();
        let config = crate::config::Config::defaults().with_overrides(&refs).unwrap();
        assert_eq!(config.dynamics.cyclist_startled.lateral_velocity, crate::reach::sets::Interval::from([-2.0, 2.0]));
        assert_eq!(config.dqn.max_steps, 1000);
        assert!(!named.is_default() && NamedConfiguration::default().is_default());
        // A child carries its configuration in the store and reads it back unchanged.
        let spec = JobSpec::TrainPolicy { policy: PolicyName::Ours, seed: 3, budget: None, configuration: Some(named) };
        assert_eq!(JobSpec::from_columns("train-policy", &spec.parameters().to_string()).unwrap(), spec);
    }
}
