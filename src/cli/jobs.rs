//! `cyclesafe jobs`: submit a job to the store's queue (through the admission `POST /v1/jobs`
//! uses: the same checks, bound, pin and words) and follow it, for scripts and operators
//! without an HTTP client.

use std::time::Duration;

use anyhow::{Context as _, Result, bail};
use clap::Subcommand;

use crate::app::jobs::JobSpec;
use crate::jobs::JobState;
use crate::store::jobs;

/// `cyclesafe jobs ...`.
#[derive(Debug, Subcommand)]
pub enum JobsCommand {
    /// Queue a job given as JSON (the body `POST /v1/jobs` takes), checked as the API checks
    /// it (the same queue bound and the same words); an evaluation of what is served runs
    /// with the artifact set the live servers serve. Prints its id.
    Submit {
        /// The job, e.g. '{"kind": "sweep", "policies": ["fisac19", "ours"], "seeds": [31, 32]}'.
        json: String,
        /// Wait until it ends, printing its progress; fail unless it succeeded.
        #[arg(long)]
        wait: bool,
    },
    /// Follow a job until it ends, printing its progress; fail unless it succeeded.
    Wait {
        /// The job's id.
        id: String,
    },
}

/// Runs `cyclesafe jobs ...`.
pub fn run(ctx: &crate::app::Context, command: &JobsCommand) -> Result<()> {
    ctx.block_on(async {
        let store = ctx.store().await?;
        match command {
            JobsCommand::Submit { json, wait: follow } => {
                let spec: JobSpec = serde_json::from_str(json).context("the job is not a valid job request")?;
                let id = admit(ctx.config(), store, spec).await?;
                println!("{id}");
                if *follow { wait(store, &id).await } else { Ok(()) }
            }
            JobsCommand::Wait { id } => wait(store, id).await,
        }
    })
}

/// Queues `spec` through the admission `POST /v1/jobs` uses (the same checks, bound and
/// words), pinned to what the live servers serve; its id.
pub(super) async fn admit(
    config: &crate::config::Config,
    store: &crate::store::Store,
    spec: JobSpec,
) -> Result<String> {
    use crate::app::jobs::admission::{Door, Pin, Unbounded};
    let import_roots = crate::app::user_files::ImportRoots::from_config(config);
    let door = Door {
        config,
        store,
        import_roots: &import_roots,
        actions: crate::nav::NavSettings::from_config(config).actions.len(),
        pin: Pin::Live,
        gate: &Unbounded,
    };
    Ok(door.admit(spec).await?)
}

/// How long a job may wait in the queue before the one following it is told that nothing
/// seems to run jobs.
const UNCLAIMED_HINT: Duration = Duration::from_secs(15);

/// How often a job that is running is reported when only its steps change.
const REPORT_EVERY: Duration = Duration::from_secs(5);

/// Follows job `id` until it ends, printing its progress (a sweep's with its running
/// children's); fails unless it succeeded.
pub(super) async fn wait(store: &crate::store::Store, id: &str) -> Result<()> {
    let mut last = String::new();
    let mut said = (String::new(), std::time::Instant::now());
    let (since, mut hinted) = (std::time::Instant::now(), false);
    loop {
        let job = match jobs::get(store, id).await {
            Ok(Some(job)) => job,
            Ok(None) => bail!("no job {id}"),
            Err(e) => {
                eprintln!("jobs: cannot read job {id} ({e}); trying again");
                tokio::time::sleep(Duration::from_secs(1)).await;
                continue;
            }
        };
        if job.state == JobState::Enqueued && !hinted && since.elapsed() >= UNCLAIMED_HINT {
            eprintln!(
                "jobs: no server or worker of this store has taken job {id} in {} s; `cyclesafe serve` and \
                 `cyclesafe worker` run jobs (service.job_kinds, --kinds)",
                UNCLAIMED_HINT.as_secs()
            );
            hinted = true;
        }
        let head =
            format!("{} {:>3.0} % {}", job.state.as_str(), 100.0 * job.progress, job.message.as_deref().unwrap_or(""));
        // A sweep's own message counts children; what each running child does follows it.
        let children = if job.kind == "sweep" && !job.state.is_finished() {
            let running = jobs::children(store, id).await.unwrap_or_default();
            running
                .iter()
                .filter(|c| c.state == JobState::Processing)
                .map(|c| format!("; {} {:.0} % {}", c.kind, 100.0 * c.progress, c.message.as_deref().unwrap_or("")))
                .collect::<String>()
        } else {
            String::new()
        };
        let line = format!("{head}{children}");
        // Each change of the job's own state or message is said at once, the steps of what
        // runs every few seconds.
        if line != last && (head != said.0 || said.1.elapsed() >= REPORT_EVERY || job.state.is_finished()) {
            eprintln!("{line}");
            last = line;
            said = (head, std::time::Instant::now());
        }
        if job.state.is_finished() {
            return match job.state {
                JobState::Succeeded => Ok(()),
                other => bail!("job {id} {}: {}", other.as_str(), job.message.unwrap_or_default()),
            };
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}
