//! The `cyclesafe` command.

use clap::Parser;
use tracing_subscriber::EnvFilter;

/// Gives the solver's rayon pool every core and keeps candle's matrix products on the calling
/// thread. candle reads `RAYON_NUM_THREADS` at every product; its networks here are small
/// (7-128-128-35), and splitting their products across threads costs more than it gains
/// (DQN training: 586 environment steps/s threaded, 2214 single-threaded, two cores).
/// `CANDLE_NUM_THREADS`, when set, is respected.
fn configure_threads() {
    let threads = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|s| s.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from));
    if rayon::ThreadPoolBuilder::new().num_threads(threads).build_global().is_err() {
        return;
    }
    let candle = std::env::var("CANDLE_NUM_THREADS").unwrap_or_else(|_| "1".to_owned());
    // SAFETY: called first thing in `main`; the rayon workers just started are idle and read
    // no environment, and no other thread exists yet.
    unsafe {
        std::env::set_var("RAYON_NUM_THREADS", &candle);
        std::env::set_var("CANDLE_NUM_THREADS", &candle);
    }
}

fn main() -> std::process::ExitCode {
    configure_threads();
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
