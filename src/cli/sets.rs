//! `cyclesafe sets`: the published artifact sets (what a replica may switch to without a
//! restart, `POST /v1/artifacts/reload`), listed or published from the artifacts folder.

use anyhow::Result;
use clap::Subcommand;

use crate::artifact::storage::ArtifactStorage;
use crate::store::artifact_sets;

/// `cyclesafe sets ...`.
#[derive(Debug, Subcommand)]
pub enum SetsCommand {
    /// The published sets, newest first: id, what published it, when.
    List,
    /// Publish what the artifacts folder holds (checked as a server checks it at start);
    /// prints the set's id. `precompute` and sweeps publish by themselves.
    Publish {
        /// What to record as its producer.
        #[arg(long, default_value = "cyclesafe sets publish")]
        produced_by: String,
    },
}

/// Runs `cyclesafe sets ...`.
pub fn run(ctx: &crate::app::Context, command: &SetsCommand) -> Result<()> {
    ctx.block_on(async {
        let store = ctx.store().await?;
        match command {
            SetsCommand::List => {
                for s in artifact_sets::list(store, 1000).await? {
                    println!("{}  {}  {}", s.id, s.published_at, s.produced_by);
                }
            }
            SetsCommand::Publish { produced_by } => {
                let config = ctx.config();
                let storage = ArtifactStorage::open(config.artifacts.url.as_deref())?;
                let (set, new) = crate::app::sets::publish(config, &storage, store, produced_by).await?;
                eprintln!("{}", if new { "published" } else { "already published" });
                println!("{}", set.id);
            }
        }
        Ok(())
    })
}
