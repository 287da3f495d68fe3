//! `cyclesafe worker`: claims and runs jobs from the shared store without serving HTTP, as
//! many CPU-bound ones at once as it has slots (one per core by default); on SIGTERM or
//! SIGINT it hands its running jobs back to the queue at their next safe point and exits.

use std::sync::Arc;

use anyhow::{Context as _, Result};
use clap::Args;

use crate::app::jobs::{JobBodies, JobEnv};
use crate::app::jobs::{JobKind, KINDS};
use crate::artifact::storage::ArtifactStorage;
use crate::jobs::runner::{Runner, RunnerEvent};
use crate::store::replicas::Replica;

/// Options of `cyclesafe worker`.
#[derive(Debug, Args)]
pub struct WorkerArgs {
    /// The kinds of job to run, comma-separated (default: every kind).
    #[arg(long, value_delimiter = ',', env = "CYCLESAFE_WORKER_KINDS", value_parser = JobKind::parse)]
    pub kinds: Vec<JobKind>,
    /// CPU-bound jobs at once (default: one per core).
    #[arg(long, env = "CYCLESAFE_WORKER_SLOTS", value_parser = clap::value_parser!(u16).range(1..=256))]
    pub slots: Option<u16>,
}

/// Runs `cyclesafe worker` until a signal.
pub fn run(ctx: &crate::app::Context, args: &WorkerArgs) -> Result<()> {
    let config = ctx.config();
    let kinds = if args.kinds.is_empty() { JobKind::ALL.to_vec() } else { args.kinds.clone() };
    let slots = args.slots.map_or_else(|| std::thread::available_parallelism().map_or(1, usize::from), usize::from);
    let storage = ArtifactStorage::open(config.artifacts.url.as_deref())?;
    ctx.block_on(async {
        let shutdown = crate::service::shutdown_signal()?;
        let store = ctx.store().await?.clone();
        let id = crate::service::state::replica_id("worker");
        let names: Vec<&str> = kinds.iter().map(|k| k.as_str()).collect();
        let me = Replica {
            id: id.clone(),
            // A worker serves no artifact set: on a shared store it takes no job pinned to one.
            artifact_set: String::new(),
            address: format!("worker ({} slot(s): {})", slots, names.join(", ")),
            version: env!("CARGO_PKG_VERSION").into(),
            started_at: String::new(),
            seen_at: String::new(),
        };
        let runner = Runner {
            store: store.clone(),
            me,
            parts: serde_json::json!([]),
            lease_s: config.service.job_lease_s,
            kinds: kinds.into_iter().map(JobKind::info).collect(),
            known: KINDS.to_vec(),
            slots,
            observe: Arc::new(|_: RunnerEvent| {}),
            serving: Arc::new(String::new),
        };
        let env = JobEnv {
            config: config.clone(),
            store: store.clone(),
            storage,
            import_roots: crate::app::user_files::ImportRoots::from_config(config),
            serving: None,
        };
        let (stop, stopped) = tokio::sync::watch::channel(false);
        tracing::info!("worker {id} ready: {slots} slot(s), kinds {}", names.join(", "));
        println!("worker {id} running {} with {slots} slot(s)", names.join(", "));
        let running = tokio::spawn(runner.run(Arc::new(JobBodies(Arc::new(env))), Arc::default(), stopped));
        shutdown.await;
        let _ = stop.send(true);
        running.await.context("the job runner")?;
        if let Err(e) = crate::store::replicas::deregister(&store, &id).await {
            tracing::warn!("cannot remove this worker's record: {e}");
        }
        println!("worker {id} stopped");
        Ok(())
    })
}
