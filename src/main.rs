//! The `cyclesafe` command.

use std::io::IsTerminal;

use clap::Parser;
use cyclesafe::cli::LogFormat;
use tracing_subscriber::filter::Targets;
use tracing_subscriber::prelude::*;

// The service allocates a little per request on several threads; mimalloc's per-thread heaps
// take about a fifth of glibc malloc's time there (`scripts/bench-load.sh`).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    let cli = cyclesafe::cli::Cli::parse();
    // RUST_LOG: `target=level` directives, comma-separated (`info,cyclesafe::access=off`);
    // unset or not understood: info.
    let filter: Targets = std::env::var("RUST_LOG")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| Targets::new().with_default(tracing::Level::INFO));
    let logs = tracing_subscriber::fmt().with_writer(std::io::stderr);
    match cli.global.log_format {
        // One JSON object per line, for log collectors.
        LogFormat::Json => logs.json().with_current_span(false).finish().with(filter).init(),
        // Colour only on a terminal.
        LogFormat::Text => logs.with_ansi(std::io::stderr().is_terminal()).finish().with(filter).init(),
    }
    match cyclesafe::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
