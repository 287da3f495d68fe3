//! The job kinds (docs/architecture.md, "Jobs"): one file per kind holds its request type,
//! its checks, its admission, whether it is pinned to an artifact set, its schema and its
//! run, behind [`Kind`]; the [`registry!`] line below lists them. From that line come the
//! request every door reads ([`JobSpec`], a union tagged by `kind`), the kinds' names
//! ([`JobKind`]), what the runner and metrics know of each ([`KINDS`]), and the OpenAPI
//! schema `JobRequest`, composed of each kind's own.

use std::future::Future;
use std::sync::Arc;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use utoipa::openapi::{RefOr, Schema};

use super::JobEnv;
use super::admission::{Door, Gate, Refusal};
use crate::config::Config;
use crate::jobs::runner::{Lease, Outcome};
use crate::jobs::{Job, KindInfo};

/// One kind of job: its request (this type, serialised as the job's parameters), and what
/// is done with it. Adding a kind is a file with a type implementing this, and its line in
/// [`registry!`]'s list.
pub trait Kind:
    Clone
    + std::fmt::Debug
    + PartialEq
    + Serialize
    + DeserializeOwned
    + utoipa::ToSchema
    + Into<JobSpec>
    + Send
    + Sync
    + 'static
{
    /// Its name in the store, the API and metrics (the registry's variant name in kebab
    /// case; a test checks that they agree).
    const NAME: &'static str;
    /// Whether it takes one of a runner's CPU slots (a coordinator, waiting on other jobs,
    /// takes none).
    const USES_CPU: bool = true;
    /// Whether `GET /v1/jobs/{id}/results` answers for it (a Table I and its rows).
    const HAS_RESULTS: bool = false;

    /// Whether this request runs with the artifacts of the replica it was submitted to (on a
    /// shared store, only replicas serving that artifact set claim it).
    fn pinned(&self) -> bool {
        false
    }

    /// The request with repeats counted once (what is checked, stored and compared).
    fn normalized(self) -> Self {
        self
    }

    /// Checks against the configuration, as `--set` checks its keys: the field at fault and
    /// what is wrong.
    fn check(&self, _config: &Config) -> Result<(), (&'static str, String)> {
        Ok(())
    }

    /// The checks that read the store or files, at admission; the request as it is queued.
    fn admit<G: Gate>(self, _door: &Door<'_, G>) -> impl Future<Output = Result<Self, Refusal>> + Send {
        async move { Ok(self) }
    }

    /// The jobs its admission adds to the queues: itself (a sweep, its children too).
    fn planned(&self, _config: &Config) -> Vec<JobSpec> {
        vec![self.clone().into()]
    }

    /// Changes its schema (an object with its fields and `kind`, as the OpenAPI document
    /// holds it) where the types cannot say what the checks do.
    fn refine_schema(_schema: &mut serde_json::Value) {}

    /// Does the job, checking `lease` at its safe points.
    fn run(self, env: Arc<JobEnv>, lease: Lease, job: Job) -> impl Future<Output = Outcome> + Send;
}

/// The registry: each line a kind's variant, its type, and a line saying what it is.
macro_rules! registry {
    ($($(#[doc = $doc:literal])* $variant:ident($kind:ty),)*) => {
        /// What a job does, as every door reads it and the store keeps it (the `kind` column
        /// and the other fields as the `parameters` JSON): one kind's request.
        #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
        #[serde(tag = "kind", rename_all = "kebab-case")]
        pub enum JobSpec {
            $($(#[doc = $doc])* $variant($kind),)*
        }

        /// The kinds of job.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
        #[serde(rename_all = "kebab-case")]
        pub enum JobKind {
            $($(#[doc = $doc])* $variant,)*
        }

        $(impl From<$kind> for JobSpec {
            fn from(k: $kind) -> Self {
                Self::$variant(k)
            }
        })*

        /// Every kind's name, in the registry's order.
        pub static KIND_NAMES: &[&str] = &[$(<$kind>::NAME,)*];

        /// What the runner and metrics know of each kind, in the registry's order.
        pub static KINDS: &[KindInfo] = &[$(KindInfo { name: <$kind>::NAME, uses_cpu: <$kind>::USES_CPU },)*];

        impl JobKind {
            /// Every kind (what metrics show from the start and the API accepts).
            pub const ALL: &'static [Self] = &[$(Self::$variant,)*];

            /// The name in the store, the API and metrics.
            pub fn as_str(self) -> &'static str {
                match self {
                    $(Self::$variant => <$kind>::NAME,)*
                }
            }

            /// Whether `GET /v1/jobs/{id}/results` answers for it.
            pub fn has_results(self) -> bool {
                match self {
                    $(Self::$variant => <$kind>::HAS_RESULTS,)*
                }
            }

            /// What the runner knows of it.
            pub fn info(self) -> KindInfo {
                KindInfo { name: self.as_str(), uses_cpu: match self { $(Self::$variant => <$kind>::USES_CPU,)* } }
            }
        }

        impl JobSpec {
            /// Its kind.
            pub fn kind(&self) -> JobKind {
                match self {
                    $(Self::$variant(_) => JobKind::$variant,)*
                }
            }

            /// The same request with repeats counted once.
            pub fn normalized(self) -> Self {
                match self {
                    $(Self::$variant(k) => Self::$variant(k.normalized()),)*
                }
            }

            /// Whether it runs with the artifacts of the replica it was submitted to.
            pub fn pinned_to_artifact_set(&self) -> bool {
                match self {
                    $(Self::$variant(k) => k.pinned(),)*
                }
            }

            /// Checks it against the configuration: the field at fault and what is wrong.
            pub fn check(&self, config: &Config) -> Result<(), (&'static str, String)> {
                match self {
                    $(Self::$variant(k) => k.check(config),)*
                }
            }

            /// Its kind's admission checks; the request as it is queued.
            pub async fn admit<G: Gate>(self, door: &Door<'_, G>) -> Result<Self, Refusal> {
                match self {
                    $(Self::$variant(k) => k.admit(door).await.map(Self::$variant),)*
                }
            }

            /// The jobs its admission adds to the queues.
            pub fn planned(&self, config: &Config) -> Vec<JobSpec> {
                match self {
                    $(Self::$variant(k) => k.planned(config),)*
                }
            }

            /// Runs it.
            pub fn run(
                self,
                env: Arc<JobEnv>,
                lease: Lease,
                job: Job,
            ) -> std::pin::Pin<Box<dyn Future<Output = Outcome> + Send>> {
                match self {
                    $(Self::$variant(k) => Box::pin(k.run(env, lease, job)),)*
                }
            }
        }

        /// Each kind's name, and the name and schema of its arm of `JobRequest`: its own
        /// object with `kind` added.
        fn kind_schemas() -> Vec<(&'static str, String, RefOr<Schema>)> {
            vec![$((<$kind>::NAME, arm_name::<$kind>(), tagged::<$kind>()),)*]
        }

        /// Each kind's refinement of its arm of `JobRequest` in an OpenAPI document (what
        /// the typed schema cannot hold, such as `not`).
        pub fn refine_document(doc: &mut serde_json::Value) {
            let schemas = &mut doc["components"]["schemas"];
            schemas["JobRequest"]["example"] = serde_json::json!({"kind": "evaluate"});
            $(<$kind>::refine_schema(&mut schemas[arm_name::<$kind>()]);)*
        }

        /// The schemas each kind's refers to.
        fn referred_schemas(out: &mut Vec<(String, RefOr<Schema>)>) {
            $(<$kind as utoipa::ToSchema>::schemas(out);)*
        }
    };
}

registry! {
    /// Table I on the held-out test events.
    Evaluate(super::evaluate::Evaluate),
    /// An SPMD import.
    ImportSpmd(super::import::ImportSpmd),
    /// A value function.
    SolveValue(super::solve_value::SolveValue),
    /// The comfort model.
    TrainComfort(super::train_comfort::TrainComfort),
    /// One DQN run.
    TrainPolicy(super::train_policy::TrainPolicy),
    /// A seed sweep (a coordinator of other jobs).
    Sweep(super::sweep::Sweep),
}

impl JobKind {
    /// The kinds `names` lists (`"all"`: every kind), as `service.job_kinds` and `cyclesafe
    /// worker --kinds` name them.
    pub fn named(names: &[String]) -> Result<Vec<Self>, String> {
        if names.iter().any(|n| n == "all") {
            return Ok(Self::ALL.to_vec());
        }
        names.iter().map(|n| Self::parse(n)).collect()
    }

    /// The kind of a name.
    pub fn parse(name: &str) -> Result<Self, String> {
        Self::ALL.iter().copied().find(|k| k.as_str() == name).ok_or_else(|| {
            let known: Vec<&str> = Self::ALL.iter().map(|k| k.as_str()).collect();
            format!("unknown job kind `{name}`; known: {}", known.join(", "))
        })
    }
}

impl JobSpec {
    /// Its fields other than the kind, as stored in `parameters`.
    pub fn parameters(&self) -> serde_json::Value {
        let mut v = serde_json::to_value(self).expect("a job spec serialises");
        v.as_object_mut().map(|o| o.remove("kind"));
        v
    }

    /// The request of a stored job (its kind and parameters); the error says what is wrong.
    pub fn of(job: &Job) -> Result<Self, String> {
        Self::from_columns(&job.kind, job.parameters.clone())
    }

    /// From a kind's name and its parameters (what the store keeps).
    pub fn from_columns(kind: &str, parameters: serde_json::Value) -> Result<Self, String> {
        let bad = |e: String| format!("job of kind `{kind}` with parameters {parameters}: {e}");
        JobKind::parse(kind)?;
        let mut v = parameters.clone();
        let o = v.as_object_mut().ok_or_else(|| bad("not an object".into()))?;
        o.insert("kind".into(), kind.into());
        serde_json::from_value(v).map_err(|e| bad(e.to_string()))
    }

    /// What the store is given to keep it, with `parameters` its [`JobSpec::parameters`].
    pub fn new_job<'a>(&self, parameters: &'a serde_json::Value) -> crate::store::jobs::NewJob<'a> {
        crate::store::jobs::NewJob { kind: self.kind().as_str(), parameters }
    }
}

/// The component name of kind `K`'s arm of `JobRequest` (`EvaluateJob`).
fn arm_name<K: Kind>() -> String {
    format!("{}Job", <K as utoipa::ToSchema>::name())
}

/// Kind `K`'s schema as one arm of `JobRequest`: its object with the `kind` tag required and
/// no other field.
fn tagged<K: Kind>() -> RefOr<Schema> {
    let mut schema = serde_json::to_value(<K as utoipa::PartialSchema>::schema()).expect("a schema serialises");
    let o = schema.as_object_mut().expect("a kind's request is an object");
    let properties = o.entry("properties").or_insert_with(|| serde_json::json!({}));
    properties["kind"] = serde_json::json!({ "type": "string", "enum": [K::NAME] });
    let required = o.entry("required").or_insert_with(|| serde_json::json!([]));
    if let Some(r) = required.as_array_mut() {
        r.push("kind".into());
        r.sort_by(|a, b| a.as_str().cmp(&b.as_str()));
        r.dedup();
    }
    o.insert("additionalProperties".into(), false.into());
    serde_json::from_value(schema).expect("the tagged schema reads back")
}

impl utoipa::PartialSchema for JobSpec {
    fn schema() -> RefOr<Schema> {
        let mut one_of = utoipa::openapi::schema::OneOfBuilder::new().description(Some(
            "What a job does, as submitted through the API and kept in the store (the `kind` column\nand the \
                 other fields as the `parameters` JSON): one kind's request.",
        ));
        let mut mapping = Vec::new();
        for (kind, name, _) in kind_schemas() {
            let at = format!("#/components/schemas/{name}");
            one_of = one_of.item(utoipa::openapi::Ref::new(at.clone()));
            mapping.push((kind, at));
        }
        // Which arm a request is, by its `kind` (generated clients read it to type requests).
        let discriminator = utoipa::openapi::Discriminator::with_mapping("kind", mapping);
        RefOr::T(Schema::OneOf(one_of.discriminator(Some(discriminator)).build()))
    }
}

impl utoipa::ToSchema for JobSpec {
    fn name() -> std::borrow::Cow<'static, str> {
        "JobRequest".into()
    }

    fn schemas(out: &mut Vec<(String, RefOr<Schema>)>) {
        out.extend(kind_schemas().into_iter().map(|(_, name, schema)| (name, schema)));
        referred_schemas(out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_is_named_as_the_api_spells_it() {
        for &kind in JobKind::ALL {
            // The registry's name is the one the API, the store and metrics read and write.
            assert_eq!(serde_json::to_value(kind).unwrap(), kind.as_str());
            assert_eq!(JobKind::parse(kind.as_str()), Ok(kind));
            assert_eq!(kind.info(), KINDS[JobKind::ALL.iter().position(|k| *k == kind).unwrap()]);
        }
        assert_eq!(KINDS.len(), JobKind::ALL.len());
        let spec = JobSpec::from_columns("import-spmd", serde_json::json!({"dir": "data/x"})).unwrap();
        assert_eq!(spec.kind(), JobKind::ImportSpmd);
        assert_eq!(JobSpec::from_columns(spec.kind().as_str(), spec.parameters()).unwrap(), spec);
        assert!(JobSpec::from_columns("import-spmd", serde_json::json!([1])).unwrap_err().contains("not an object"));
        assert!(JobKind::parse("retrain").unwrap_err().contains("known: evaluate, import-spmd"));
        assert!(JobSpec::from_columns("retrain", serde_json::json!({})).unwrap_err().contains("unknown job kind"));
    }

    #[test]
    fn requests_read_as_the_schema_says() {
        use super::super::sweep::Sweep;
        use super::super::train_policy::TrainPolicy;
        // Integers as JSON Schema counts them (`31.0` too), within the schema's int64.
        let spec: JobSpec =
            serde_json::from_str(r#"{"kind": "sweep", "policies": ["ours"], "seeds": [31.0, 32]}"#).unwrap();
        assert!(matches!(spec, JobSpec::Sweep(Sweep { ref seeds, .. }) if seeds == &[31, 32]));
        let too_big = r#"{"kind": "train-policy", "policy": "ours", "seed": 9223372036854775808}"#;
        assert!(serde_json::from_str::<JobSpec>(too_big).unwrap_err().to_string().contains("expected an integer"));
        let fraction = r#"{"kind": "train-policy", "policy": "ours", "seed": 1, "budget": 2.5}"#;
        assert!(serde_json::from_str::<JobSpec>(fraction).is_err());
        // No field beyond a kind's own.
        let extra = r#"{"kind": "import-spmd", "dir": "x", "policies": {}}"#;
        assert!(serde_json::from_str::<JobSpec>(extra).unwrap_err().to_string().contains("unknown field"));
        // An evaluation's `sweep` and `policies`, when given, say something: the schema's
        // string and non-empty map, as the server reads them.
        assert!(serde_json::from_str::<JobSpec>(r#"{"kind": "evaluate", "sweep": null}"#).is_err());
        let empty = serde_json::from_str::<JobSpec>(r#"{"kind": "evaluate", "policies": {}}"#).unwrap_err();
        assert!(empty.to_string().contains("names no policy"), "{empty}");
        let plain: JobSpec = serde_json::from_str(r#"{"kind": "evaluate"}"#).unwrap();
        assert_eq!(plain, JobSpec::Evaluate(Default::default()));
        // A child carries its configuration in the store and reads it back unchanged.
        let named = crate::jobs::NamedConfiguration {
            name: "wide".into(),
            set: [("dqn.max_steps".to_owned(), serde_json::json!(1000))].into(),
        };
        let spec = JobSpec::from(TrainPolicy {
            policy: crate::nav::PolicyName::Ours,
            seed: 3,
            budget: None,
            configuration: Some(named),
        });
        assert_eq!(JobSpec::from_columns("train-policy", spec.parameters()).unwrap(), spec);
    }

    #[test]
    fn the_request_schema_is_each_kinds_object_tagged_and_closed() {
        let schema = serde_json::to_value(<JobSpec as utoipa::PartialSchema>::schema()).unwrap();
        let refs = schema["oneOf"].as_array().expect("a union");
        let mut components = Vec::new();
        <JobSpec as utoipa::ToSchema>::schemas(&mut components);
        assert_eq!(refs.len(), JobKind::ALL.len());
        for (at, kind) in refs.iter().zip(JobKind::ALL) {
            // Each arm is a component, which the discriminator maps the kind's name to.
            let at = at["$ref"].as_str().expect("a reference");
            assert_eq!(schema["discriminator"]["mapping"][kind.as_str()], at);
            let name = at.strip_prefix("#/components/schemas/").unwrap();
            let (_, arm) = components.iter().find(|(n, _)| n == name).expect("the arm is a component");
            let arm = serde_json::to_value(arm).unwrap();
            assert_eq!(schema["discriminator"]["propertyName"], "kind");
            assert_eq!(arm["properties"]["kind"]["enum"], serde_json::json!([kind.as_str()]));
            assert!(arm["required"].as_array().unwrap().contains(&"kind".into()), "{arm}");
            assert_eq!(arm["additionalProperties"], false);
        }
    }
}
