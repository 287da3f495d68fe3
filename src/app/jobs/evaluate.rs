//! The `evaluate` kind: Table I on the test split, stored as an evaluation run. Of what a
//! serving replica serves (the default), or of exactly the runs of a sweep, one run per
//! configuration. The safe points for cancellation are between policies; nothing is stored
//! until the end, in one transaction per run.

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::admission::{Door, Gate, Refusal};
use super::kinds::Kind;
use super::sweep::Sweep;
use super::{JobEnv, Throttled, configured, memory};
use crate::app::custom_policy::PolicyFile;
use crate::app::{Artifacts, Contestants, CustomPolicy, ValueFunctions, evaluate_test_events};
use crate::artifact::Configuration as _;
use crate::artifact::policy_artifact::LoadedPolicy;
use crate::config::Config;
use crate::eval::{EvalPolicy, RunSummary};
use crate::jobs::runner::{JobEnd, Lease, Outcome};
use crate::jobs::{Job, JobState, Standing};
use crate::nav::NavSettings;
use crate::reach::ValueFunctionName;
use crate::store::StoreError;
use crate::store::evaluations::{JobCompletion, RunOrigin};
use crate::store::events::{self, StoredEvent};
use crate::store::jobs;
use crate::store::splits::Split;

/// Table I on the held-out test events (human, fisac19, ours, ours + filter), stored as
/// an evaluation run; `GET /v1/jobs/{id}/results` gives the table and per-event rows.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Evaluate {
    /// The value function listed first (default: `evaluation.scored_by`); every configured
    /// one scores every row.
    #[serde(default)]
    #[schema(example = "comfort")]
    pub scored_by: Option<ValueFunctionName>,
    /// Score exactly the runs of this sweep job (its policies and seeds, per
    /// configuration) instead of the artifacts the replica serves (not with `policies`).
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "crate::app::jobs::fields::present::string"
    )]
    #[schema(value_type = String, format = Uuid)]
    pub sweep: Option<String>,
    /// Also score users' policies (not with `sweep`; at most 8): name -> ONNX file on the
    /// server below one of the import roots (`service.import_roots`; a relative path is
    /// taken relative to each root), with input `observation` `[batch, 7]` and output
    /// `[batch, 35]` with the default actions (a score per action). Each gets a row of
    /// Table I and its differences against human, fisac19 and ours.
    #[serde(
        default,
        skip_serializing_if = "BTreeMap::is_empty",
        deserialize_with = "crate::app::jobs::fields::present::policies"
    )]
    #[schema(value_type = crate::jobs::PolicyFiles)]
    pub policies: BTreeMap<String, String>,
}

impl Kind for Evaluate {
    const NAME: &'static str = "evaluate";
    const HAS_RESULTS: bool = true;

    /// An evaluation of what is served runs with the submitting replica's set; one of a
    /// sweep's runs with those runs' artifacts.
    fn pinned(&self) -> bool {
        self.sweep.is_none()
    }

    fn check(&self, _config: &Config) -> Result<(), (&'static str, String)> {
        if self.sweep.is_some() && !self.policies.is_empty() {
            return Err((
                "policies",
                "a sweep's evaluation scores the sweep's runs only; submit policies without sweep".into(),
            ));
        }
        let most = crate::app::custom_policy::MAX_POLICIES;
        if self.policies.len() > most {
            return Err(("policies", format!("at most {most} policies per evaluation, not {}", self.policies.len())));
        }
        for name in self.policies.keys() {
            crate::eval::PolicyLabel::new(name).map_err(|e| ("policies", e))?;
        }
        Ok(())
    }

    async fn admit<G: Gate>(self, door: &Door<'_, G>) -> Result<Self, Refusal> {
        let Self { scored_by, sweep, policies } = self;
        if let Some(name) = scored_by.filter(|n| sweep.is_none() && !door.functions().contains(n)) {
            return Err(Refusal::invalid(
                "scored_by",
                format!("the {} value function is not configured", name.as_str()),
            ));
        }
        let sweep = match sweep {
            Some(id) => {
                let (id, spec) = door.sweep(&id).await?;
                check_evaluation_of(door.config, &spec).map_err(|(field, message)| Refusal::invalid(field, message))?;
                Some(id)
            }
            None => None,
        };
        Ok(Self { scored_by, sweep, policies: door.policies(policies).await? })
    }

    /// Scores a sweep's runs or the served set with users' policies, not both.
    fn refine_schema(schema: &mut serde_json::Value) {
        schema["not"] = serde_json::json!({ "required": ["sweep", "policies"] });
    }

    async fn run(self, env: Arc<JobEnv>, lease: Lease, job: Job) -> Outcome {
        match &self.sweep {
            None => {
                let pinned = (job.artifact_set.as_deref(), job.attempts);
                serving(&env, &lease, self.scored_by, pinned, &self.policies).await
            }
            Some(sweep_id) => sweep(&env, &lease, self.scored_by, sweep_id).await,
        }
    }
}

/// Checks an evaluation of the runs of `sweep` against the memory budget: each of its
/// configurations' value functions is loaded in the process that runs it.
pub fn check_evaluation_of(base: &Config, sweep: &Sweep) -> Result<(), (&'static str, String)> {
    for named in super::sweep::configurations(&sweep.configurations) {
        let (config, _) = configured(base, Some(&named), None).map_err(|e| ("sweep", e))?;
        memory::within_budget(base, &format!("evaluating configuration {}", named.name), memory::evaluation(&config))
            .map_err(|e| ("sweep", e))?;
    }
    Ok(())
}

/// What one evaluation scores: value functions, policy runs and the settings they drive with.
struct Scored<'a> {
    config: &'a Config,
    nav: &'a NavSettings,
    values: &'a ValueFunctions,
    policies: Vec<&'a LoadedPolicy>,
}

/// Table I of `scored` on `test`, on the blocking pool; `None` when stopped.
async fn table(
    lease: &Lease,
    scored: impl FnOnce() -> Result<(Arc<dyn ScoredSource>, Option<tokio::sync::OwnedSemaphorePermit>), String>
    + Send
    + 'static,
    custom: Vec<CustomPolicy>,
    test: Vec<StoredEvent>,
    scored_by: ValueFunctionName,
    share: (f64, f64),
) -> Result<Option<(crate::eval::Evaluation, RunSummary)>, String> {
    let throttled = Throttled::every(lease, std::time::Duration::ZERO);
    tokio::task::spawn_blocking(move || {
        let (source, _permit) = scored()?;
        let s = source.scored();
        if s.values.get(scored_by).is_none() {
            return Err(format!("the {} value function is not configured", scored_by.as_str()));
        }
        let progress = |f: f64, what: &str| {
            throttled.report(share.0 + share.1 * f, || format!("running {what}"));
            if throttled.stop() { std::ops::ControlFlow::Break(()) } else { std::ops::ControlFlow::Continue(()) }
        };
        let runs = Contestants { trained: s.policies, custom: &custom };
        match evaluate_test_events(s.config, s.nav, s.values, runs, &test, scored_by, progress) {
            Ok(done) => Ok(Some(done)),
            Err(err) if err.is::<crate::eval::Cancelled>() => Ok(None),
            Err(err) => Err(format!("{err:#}")),
        }
    })
    .await
    .map_err(|e| format!("the evaluation panicked: {e}"))?
}

/// Whatever holds the models an evaluation scores.
trait ScoredSource: Send + Sync {
    fn scored(&self) -> Scored<'_>;
}

struct Served(Arc<dyn super::ServedArtifacts>, NavSettings, Config);

impl ScoredSource for Served {
    fn scored(&self) -> Scored<'_> {
        Scored { config: &self.2, nav: &self.1, values: self.0.values(), policies: self.0.policies() }
    }
}

struct Loaded(Artifacts, NavSettings, Config);

impl ScoredSource for Loaded {
    fn scored(&self) -> Scored<'_> {
        Scored { config: &self.2, nav: &self.1, values: &self.0.values, policies: self.0.policies.iter().collect() }
    }
}

/// The test events, once the store's splits are those the policies were trained on (an
/// import since then reassigns them).
async fn test_events(env: &JobEnv, fingerprints: &[(String, String)]) -> Result<Vec<StoredEvent>, String> {
    let fp = events::current_fingerprint(&env.store).await.map_err(|e| e.to_string())?;
    if let Some((name, _)) = fingerprints.iter().find(|(_, f)| *f != fp) {
        return Err(format!(
            "the store's events changed since the {name} policy was trained (an import reassigns the splits); \
             run `cyclesafe precompute` and restart the service"
        ));
    }
    events::load_split(&env.store, Split::Test).await.map_err(|e| e.to_string())
}

fn message_of(summary: &RunSummary) -> String {
    format!(
        "{} events x {} rows of Table I ({} seeds each) in {:.2} s",
        summary.events,
        summary.tables.first().map_or(0, |t| t.rows.len()),
        summary.seeds,
        summary.wall_time_s
    )
}

/// The users' policies of an evaluation job, each file below an import root (resolved
/// again here: a worker has its own roots), meeting the policy contract, probed in a child.
async fn custom_policies(env: &JobEnv, policies: &BTreeMap<String, String>) -> Result<Vec<CustomPolicy>, String> {
    let nav = NavSettings::from_config(&env.config);
    let (policies, roots, actions) = (policies.clone(), env.import_roots.clone(), nav.actions.len());
    let files = tokio::task::spawn_blocking(move || PolicyFile::read_below_roots(&policies, &roots, actions))
        .await
        .map_err(|e| format!("reading the policies panicked: {e}"))?
        .map_err(|e| e.to_string())?;
    CustomPolicy::load_all(files, &nav, crate::app::child::Limits::probe(&env.config)).await
}

/// Table I of the artifacts the replica serves (a worker loads the configured ones).
pub async fn serving(
    env: &JobEnv,
    lease: &Lease,
    scored_by: Option<ValueFunctionName>,
    (pinned, attempts): (Option<&str>, i64),
    policies: &BTreeMap<String, String>,
) -> Outcome {
    let scored_by = scored_by.unwrap_or(env.config.evaluation.scored_by);
    if lease.progress(0.0, "loading the test events").await != Standing::Held {
        return Ok(JobEnd::Canceled("canceled before it started; nothing was stored".into()));
    }
    let custom = custom_policies(env, policies).await?;
    let config = env.config.clone();
    let (source, artifact_set, permit): (Arc<dyn ScoredSource>, String, _) = match &env.serving {
        Some(s) => {
            // The evaluation is CPU work like any other: it waits for a slot.
            let permit = s.cpu().acquire_owned().await.map_err(|e| e.to_string())?;
            let set = s.current();
            let id = set.artifact_set().to_owned();
            // Claimed for the set it was submitted with; a reload between the claim and now
            // would score another: the job goes to a replica that serves its set, if one does.
            if let Some(pinned) = pinned.filter(|p| *p != id) {
                let window = 3.0 * env.config.service.job_lease_s;
                let live = crate::store::replicas::live(&env.store, window).await.map_err(|e| e.to_string())?;
                // Not this replica, whose record may still name the set it left.
                let sets: Vec<&str> =
                    live.iter().filter(|r| r.id != lease.replica()).map(|r| r.artifact_set.as_str()).collect();
                let handed = (attempts, crate::jobs::MAX_ATTEMPTS);
                return after_switch(pinned, &id, env.store.backend(), &sets, handed);
            }
            let missing = set.missing();
            if !missing.is_empty() {
                return Err(format!(
                    "the served artifact set {} lacks {} (still being computed, or not computed); submit the \
                     evaluation again once the complete set is served (GET /readyz says)",
                    crate::artifact::short(&id),
                    missing.join(", ")
                ));
            }
            (Arc::new(Served(set, s.nav().clone(), config.clone())), id, Some(permit))
        }
        None => {
            // A worker evaluates the configured artifacts, fetched from the shared storage.
            let root = std::path::Path::new("");
            env.storage.pull(config.artifacts_dir(), root).await.map_err(|e| e.to_string())?;
            let loaded = tokio::task::spawn_blocking(move || Artifacts::load(&config, None))
                .await
                .map_err(|e| e.to_string())?
                .map_err(|e| format!("{e:#}"))?;
            let set = loaded.set().id;
            let nav = NavSettings::from_config(&env.config);
            (Arc::new(Loaded(loaded, nav, env.config.clone())), set, None)
        }
    };
    let fingerprints: Vec<(String, String)> = source
        .scored()
        .policies
        .iter()
        .map(|p| (p.meta.name.as_str().to_owned(), p.meta.data_fingerprint.clone()))
        .collect();
    let test = test_events(env, &fingerprints).await?;
    let recorded = CustomPolicy::recorded(&custom);
    let Some((evaluation, summary)) =
        table(lease, move || Ok((source, permit)), custom, test, scored_by, (0.0, 0.95)).await?
    else {
        return Ok(JobEnd::Canceled("canceled between policies; nothing was stored".into()));
    };
    let mut config = env.config.recorded();
    if !policies.is_empty()
        && let Some(o) = config.as_object_mut()
    {
        o.insert("custom_policies".into(), recorded);
    }
    // The run, its rows and the job's end in one transaction: a crash leaves either nothing
    // (the job runs again) or everything.
    let message = message_of(&summary);
    let by = format!("job {}", lease.id());
    let origin = RunOrigin {
        produced_by: &by,
        artifact_set: Some(&artifact_set),
        job: Some(JobCompletion { id: lease.id(), owner: lease.replica(), message: &message }),
    };
    match crate::app::save_run(&env.store, &config, scored_by, &summary, &evaluation.rows, origin).await {
        Ok(id) => Ok(JobEnd::Recorded(format!("evaluation run {id}: {message}"))),
        Err(StoreError::LeaseLost(_)) => {
            lease.note(Standing::Lost);
            Ok(JobEnd::Canceled("lease lost; nothing was stored".into()))
        }
        Err(e) => Err(e.to_string()),
    }
}

/// What becomes of an evaluation pinned to set `pinned` that a replica now serving `serving`
/// claimed before it switched (its `attempts`th claim of at most `most`): back to the queue
/// while another live replica of a shared store serves its set (the claim there filters by
/// set, so one of those takes it) and the claims have not run out (a replica of that set
/// that runs no evaluations would otherwise leave it waiting), else failed, saying why (on
/// SQLite the one process takes every job, so a job handed back would come straight back).
fn after_switch(
    pinned: &str,
    serving: &str,
    backend: crate::store::Backend,
    live: &[&str],
    (attempts, most): (i64, i64),
) -> Outcome {
    if backend == crate::store::Backend::Postgres && live.contains(&pinned) && attempts < most {
        return Ok(JobEnd::HandBack(format!(
            "this replica switched to artifact set {serving} after it claimed the job; queued again for a replica \
             serving set {pinned}"
        )));
    }
    let why = if live.contains(&pinned) {
        format!("no replica serving it took it in {attempts} claims")
    } else {
        "no other live replica serves it".to_owned()
    };
    Err(format!(
        "submitted for artifact set {pinned}, and {why} (this one switched to {serving} after it claimed the job); \
         submit it again to evaluate what is served now"
    ))
}

/// Table I over exactly the runs of a succeeded sweep: one stored run per configuration,
/// and `ours - fisac19` of each side by side in the result. Each run is stored when made (a
/// sweep evaluation stopped part-way keeps the runs it stored; run again, it stores them again).
pub async fn sweep(env: &JobEnv, lease: &Lease, scored_by: Option<ValueFunctionName>, sweep_id: &str) -> Outcome {
    let scored_by = scored_by.unwrap_or(env.config.evaluation.scored_by);
    let sweep = jobs::get(&env.store, sweep_id).await.map_err(|e| e.to_string())?;
    let sweep = sweep.ok_or_else(|| format!("no job {sweep_id}"))?;
    let Ok(super::JobSpec::Sweep(Sweep { policies, seeds, configurations })) = super::JobSpec::of(&sweep) else {
        return Err(format!("job {sweep_id} is a {} job, not a sweep", sweep.kind));
    };
    if sweep.state != JobState::Succeeded {
        return Err(format!("sweep {sweep_id} is {}; it can be evaluated once it has succeeded", sweep.state.as_str()));
    }
    let configs = super::sweep::configurations(&configurations);
    let mut runs = BTreeMap::new();
    let mut first_run = None;
    for (k, named) in configs.iter().enumerate() {
        let share = (k as f64 / configs.len() as f64, 0.95 / configs.len() as f64);
        let (config, relative) = configured(&env.config, Some(named), None)?;
        env.storage.pull(config.artifacts_dir(), &relative).await.map_err(|e| e.to_string())?;
        let (policies, seeds, c) = (policies.clone(), seeds.clone(), config.clone());
        let loaded = tokio::task::spawn_blocking(move || Artifacts::load_runs(&c, None, &policies, &seeds))
            .await
            .map_err(|e| e.to_string())?
            .map_err(|e| format!("configuration {}: {e:#}", named.name))?;
        let fingerprints: Vec<(String, String)> = loaded
            .policies
            .iter()
            .map(|p| (p.meta.name.as_str().to_owned(), p.meta.data_fingerprint.clone()))
            .collect();
        let test = test_events(env, &fingerprints).await?;
        let set = loaded.set().id;
        let nav = NavSettings::from_config(&config);
        let source: Arc<dyn ScoredSource> = Arc::new(Loaded(loaded, nav, config.clone()));
        let Some((evaluation, summary)) =
            table(lease, move || Ok((source, None)), Vec::new(), test, scored_by, share).await?
        else {
            return Ok(JobEnd::Canceled("canceled between policies; nothing more was stored".into()));
        };
        // Each configuration's run is stored as soon as it is made, while the job is still
        // this process's.
        if lease.standing() != Standing::Held {
            return Ok(JobEnd::Canceled(format!("stopped after {k} of {} configurations", configs.len())));
        }
        let recorded = config.recorded();
        let by = format!("job {} (sweep {sweep_id}, configuration {})", lease.id(), named.name);
        let origin = RunOrigin { artifact_set: Some(&set), job: None, produced_by: &by };
        let id = crate::app::save_run(&env.store, &recorded, scored_by, &summary, &evaluation.rows, origin)
            .await
            .map_err(|e| e.to_string())?;
        first_run.get_or_insert(id);
        runs.insert(named.name.clone(), configuration_result(id, named, &summary));
    }
    let lines: Vec<String> = runs
        .iter()
        .map(|(name, r)| format!("{name}: ours - fisac19 unsafe {}", r["ours_minus_fisac19"]["unsafe_percent"]))
        .collect();
    let result = serde_json::json!({ "run_id": first_run, "sweep": sweep_id, "configurations": runs });
    Ok(JobEnd::Done(format!("{} configuration(s) evaluated; {}", configs.len(), lines.join("; ")), result))
}

/// A configuration's part of a sweep evaluation's result: its run, its overrides, and
/// `ours - fisac19` under the first yardstick.
fn configuration_result(run: i64, named: &crate::jobs::NamedConfiguration, summary: &RunSummary) -> serde_json::Value {
    let difference = summary
        .tables
        .first()
        .and_then(|t| t.differences.iter().find(|d| d.a == EvalPolicy::Ours && d.b == EvalPolicy::Fisac19));
    serde_json::json!({
        "run_id": run,
        "set": named.set,
        "message": message_of(summary),
        "ours_minus_fisac19": difference,
        "markdown": summary.markdown,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::Backend;

    #[test]
    fn an_evaluation_caught_by_a_switch_goes_to_a_replica_of_its_set_or_fails_saying_why() {
        // A shared store with a live replica of the set: back to the queue, for it.
        let end = after_switch("set-a", "set-b", Backend::Postgres, &["set-b", "set-a"], (1, 3)).unwrap();
        assert!(matches!(end, JobEnd::HandBack(ref m) if m.contains("set-a") && m.contains("set-b")));
        // No other replica serves it: failed, naming both sets.
        let lost = after_switch("set-a", "set-b", Backend::Postgres, &["set-b"], (1, 3)).unwrap_err();
        assert!(lost.contains("no other live replica serves") && lost.contains("set-a") && lost.contains("set-b"));
        // Claimed and handed back as often as a job may be: failed rather than left waiting.
        let tired = after_switch("set-a", "set-b", Backend::Postgres, &["set-a"], (3, 3)).unwrap_err();
        assert!(tired.contains("in 3 claims"), "{tired}");
        // One process on SQLite takes every job: a hand-back would come straight back.
        assert!(after_switch("set-a", "set-b", Backend::Sqlite, &["set-a"], (1, 3)).is_err());
    }
}
