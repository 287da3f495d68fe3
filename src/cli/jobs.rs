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
                use crate::app::jobs::admission::{Door, Pin, Unbounded};
                let spec: JobSpec = serde_json::from_str(json).context("the job is not a valid job request")?;
                let config = ctx.config();
                let import_roots = crate::app::user_files::ImportRoots::from_config(config);
                let door = Door {
                    config,
                    store,
                    import_roots: &import_roots,
                    actions: crate::nav::NavSettings::from_config(config).actions.len(),
                    pin: Pin::Live,
                    gate: &Unbounded,
                };
                let id = door.admit(spec).await?;
                println!("{id}");
                if *follow { wait(store, &id).await } else { Ok(()) }
            }
            JobsCommand::Wait { id } => wait(store, id).await,
        }
    })
}

async fn wait(store: &crate::store::Store, id: &str) -> Result<()> {
    let mut last = String::new();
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
        let line =
            format!("{} {:>3.0} % {}", job.state.as_str(), 100.0 * job.progress, job.message.as_deref().unwrap_or(""));
        if line != last {
            eprintln!("{line}");
            last = line;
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
