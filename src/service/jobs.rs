//! The service's job runner: the runner of `jobs::runner` with the bodies of `app::jobs`,
//! lent what this replica serves (so that an evaluation scores exactly what it answers
//! with) and its CPU budget, counted in its metrics.

use std::sync::Arc;

use tokio::sync::{Semaphore, watch};

use super::state::{AppState, ServedSet, Shared};
use crate::app::ValueFunctions;
use crate::app::jobs::{JobBodies, JobEnv, ServedArtifacts, Serving};
use crate::app::jobs::{JobKind, KINDS};
use crate::artifact::policy_artifact::LoadedPolicy;
use crate::jobs::runner::{Runner, RunnerEvent};
use crate::nav::NavSettings;
use crate::store::replicas::Replica;

impl ServedArtifacts for ServedSet {
    fn values(&self) -> &ValueFunctions {
        &self.models.values
    }

    fn policies(&self) -> Vec<&LoadedPolicy> {
        self.models.policies.iter().map(|p| &**p).collect()
    }

    fn artifact_set(&self) -> &str {
        &self.set.id
    }

    fn missing(&self) -> Vec<&str> {
        self.missing.iter().map(|m| m.name.as_str()).collect()
    }
}

impl Serving for AppState {
    fn current(&self) -> Arc<dyn ServedArtifacts> {
        self.current()
    }

    fn nav(&self) -> &NavSettings {
        &self.nav
    }

    fn cpu(&self) -> Arc<Semaphore> {
        self.cpu.running()
    }
}

/// Runs the jobs of the kinds `service.job_kinds` names, `service.job_slots` CPU-bound
/// jobs at a time (the requests share the CPU), until `shutdown` turns true; records this
/// replica (serving on `address`) in the store. With no kinds it only records the replica: a
/// server that runs no jobs does not requeue, on SQLite, the jobs another process is running.
pub async fn run(state: Shared, address: String, shutdown: watch::Receiver<bool>) {
    let me = Replica {
        id: state.replica.clone(),
        artifact_set: state.current().set.id.clone(),
        address,
        version: env!("CARGO_PKG_VERSION").into(),
        started_at: String::new(),
        seen_at: String::new(),
    };
    let metrics = state.metrics.clone();
    let observe = Arc::new(move |event: RunnerEvent| match event {
        RunnerEvent::Claimed(_) => metrics.jobs_claimed.inc(),
        RunnerEvent::Finished(kind, end) => metrics.jobs_finished.with_label_values(&[kind, end.as_str()]).inc(),
    });
    // Checked when the server started.
    let kinds = JobKind::named(&state.config.service.job_kinds).unwrap_or_default();
    let runner = Runner {
        store: state.store.clone(),
        me,
        parts: serde_json::to_value(&state.current().set.parts).unwrap_or_default(),
        lease_s: state.config.service.job_lease_s,
        kinds: kinds.into_iter().map(JobKind::info).collect(),
        known: KINDS.to_vec(),
        slots: state.config.service.job_slots,
        observe,
        serving: {
            let state = state.clone();
            Arc::new(move || state.current().set.id.clone())
        },
    };
    let env = JobEnv {
        config: state.config.clone(),
        store: state.store.clone(),
        storage: state.storage.clone(),
        import_roots: state.import_roots.clone(),
        serving: Some(state.clone() as Arc<dyn Serving>),
    };
    runner.run(Arc::new(JobBodies(Arc::new(env))), state.job_wake.clone(), shutdown).await;
}
