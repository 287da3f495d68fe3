//! `cyclesafe precompute`: solve and write the value functions, the comfort model and the
//! policies (the use case is `app::precompute`; this draws its progress).

use std::time::Instant;

use anyhow::{Context as _, Result};
use clap::Args;

use super::progress::Terminal;
use crate::app::{PrecomputeOptions, precompute};

/// Options of `cyclesafe precompute`.
#[derive(Debug, Args)]
pub struct PrecomputeArgs {
    /// Recompute even artifacts that are up to date.
    #[arg(long)]
    pub force: bool,
    /// Stop after the value functions (and, for a learned map, the comfort model): no policies.
    #[arg(long, conflicts_with = "nominal_only")]
    pub values_only: bool,
    /// Stop after the nominal value function: what `serve` needs to start (the rest can
    /// follow as jobs: `precompute --jobs`).
    #[arg(long)]
    pub nominal_only: bool,
    /// Queue the precompute as jobs instead of running it here: a sweep of the configured
    /// policies and seeds, which a server or worker of the store runs (keeping what is up to
    /// date) and which publishes the set when it is done; a server that lacks parts switches
    /// to it. An equal sweep already queued or running is followed instead. Follows it until
    /// it ends, printing its progress; fails unless it succeeded.
    #[arg(long, conflicts_with_all = ["force", "values_only", "nominal_only"])]
    pub jobs: bool,
}

/// Runs `cyclesafe precompute`.
pub fn run(ctx: &crate::app::Context, args: &PrecomputeArgs) -> Result<()> {
    if args.jobs {
        return queue(ctx);
    }
    let config = ctx.config();
    let started = Instant::now();
    let terminal = Terminal::new(config);
    let options =
        PrecomputeOptions { force: args.force, values_only: args.values_only, nominal_only: args.nominal_only };
    precompute(ctx, options, &|p| terminal.show(p))?;
    let what = match (args.values_only, args.nominal_only) {
        (true, _) => " (value functions only)",
        (_, true) => " (the nominal value function only)",
        _ => "",
    };
    println!("precompute{what} finished in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}

/// `precompute --jobs`: nothing when the artifacts folder holds the complete set and it is
/// published; otherwise the configured sweep, queued (or the equal one already queued or
/// running), followed to its end, which must publish the set.
fn queue(ctx: &crate::app::Context) -> Result<()> {
    use crate::app::jobs::JobSpec;
    use crate::app::jobs::sweep::Sweep;
    let config = ctx.config();
    let started = Instant::now();
    let storage = crate::artifact::storage::ArtifactStorage::open(config.artifacts.url.as_deref())?;
    let root = std::path::Path::new("");
    ctx.block_on(async {
        let store = ctx.store().await?;
        storage.pull(config.artifacts_dir(), root).await?;
        if let Ok(complete) = crate::app::Artifacts::load(config, None) {
            let id = complete.set().id;
            if crate::store::artifact_sets::get(store, &id).await?.is_some() {
                println!("  artifact set {id}: complete and published already; nothing to queue");
                return anyhow::Ok(());
            }
        }
        let spec = JobSpec::from(Sweep::configured(config)).normalized();
        let active = crate::store::jobs::active_of_kind(store, "sweep").await?;
        let id = match active.into_iter().find(|j| JobSpec::of(j).is_ok_and(|s| s == spec)) {
            Some(job) => {
                eprintln!("precompute: following sweep {}, queued before ({})", job.id, job.state.as_str());
                job.id
            }
            None => {
                let id = super::jobs::admit(config, store, spec).await?;
                eprintln!("precompute: queued sweep {id}; a server or worker of this store runs it");
                id
            }
        };
        println!("{id}");
        super::jobs::wait(store, &id).await?;
        let job = crate::store::jobs::get(store, &id).await?.context("the sweep vanished from the store")?;
        let published = job.result.as_ref().map(|r| r["published"].clone()).unwrap_or_default();
        let Some(set) = published["artifact_set"].as_str() else {
            let why = published["why"].as_str().unwrap_or("the sweep does not say why");
            anyhow::bail!("sweep {id} succeeded but published no artifact set: {why}");
        };
        println!(
            "  artifact set {set}: published (servers whose set lacks parts switch to it; POST /v1/artifacts/reload \
             switches others)"
        );
        // What the in-process precompute draws last, from the files the jobs shared.
        storage.pull(config.artifacts_dir(), root).await?;
        anyhow::Ok(())
    })?;
    let terminal = Terminal::new(config);
    crate::app::policies::draw_curves(config, &|p| terminal.show(p))?;
    println!("precompute (as jobs) finished in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}
