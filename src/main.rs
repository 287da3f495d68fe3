//! The `cyclesafe` command.

use std::io::IsTerminal;

use clap::Parser;
use cyclesafe::cli::LogFormat;
use tracing_subscriber::EnvFilter;

// The service allocates a little per request on several threads; mimalloc's per-thread heaps
// take about a fifth of glibc malloc's time there (`scripts/bench-load.sh`).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    let cli = cyclesafe::cli::Cli::parse();
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let logs = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    match cli.global.log_format {
        // One JSON object per line, for log collectors.
        LogFormat::Json => logs.json().with_current_span(false).init(),
        // Colour only on a terminal.
        LogFormat::Text => logs.with_ansi(std::io::stderr().is_terminal()).init(),
    }
    match cyclesafe::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
