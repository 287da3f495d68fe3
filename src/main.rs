//! The `cyclesafe` command.

use clap::Parser;
use tracing_subscriber::EnvFilter;

// The service allocates a little per request on several threads; mimalloc's per-thread heaps
// take about a fifth of glibc malloc's time there (`scripts/bench-load.sh`).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")))
        .with_writer(std::io::stderr)
        .init();
    let cli = cyclesafe::cli::Cli::parse();
    match cyclesafe::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
