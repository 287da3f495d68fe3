//! `cyclesafe precompute`: solve and write the value functions, the comfort model and the
//! policies (the use case is `app::precompute`; this draws its progress).

use std::time::Instant;

use anyhow::Result;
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
    #[arg(long)]
    pub values_only: bool,
}

/// Runs `cyclesafe precompute`.
pub fn run(ctx: &crate::app::Context, args: &PrecomputeArgs) -> Result<()> {
    let config = ctx.config();
    let started = Instant::now();
    let terminal = Terminal::new(config);
    let options = PrecomputeOptions { force: args.force, values_only: args.values_only };
    precompute(ctx, options, &|p| terminal.show(p))?;
    let what = if args.values_only { " (value functions only)" } else { "" };
    println!("precompute{what} finished in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}
