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
    let filter = log_filter(std::env::var("RUST_LOG").ok().as_deref());
    // The filter decides alone: fmt's own cap (info) would hide debug and trace.
    let logs = tracing_subscriber::fmt()
        .with_max_level(tracing::level_filters::LevelFilter::TRACE)
        .with_writer(std::io::stderr);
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

/// `RUST_LOG`: `level` or `target=level` directives, comma-separated
/// (`info,cyclesafe::access=off`), spaces and empty entries ignored; unset: info. What
/// cannot be read (span or field directives, an unknown level) is said on standard error
/// and info is used.
fn log_filter(spec: Option<&str>) -> Targets {
    let info = || Targets::new().with_default(tracing::Level::INFO);
    let Some(spec) = spec else { return info() };
    let directives: Vec<&str> = spec.split(',').map(str::trim).filter(|d| !d.is_empty()).collect();
    if directives.is_empty() {
        return info();
    }
    match directives.join(",").parse::<Targets>() {
        Ok(filter) if !directives.iter().any(|d| d.contains('[')) => filter,
        _ => {
            eprintln!(
                "warning: RUST_LOG={spec:?} is not a list of `level` or `target=level` directives (span and field filters are not supported); logging at info"
            );
            info()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::log_filter;
    use tracing::Level;

    #[test]
    fn rust_log_directives_are_read_with_spaces_and_empty_entries_ignored() {
        let f = log_filter(Some(" info, cyclesafe::access=off ,,sqlx=warn "));
        assert!(f.would_enable("cyclesafe::service", &Level::INFO));
        assert!(!f.would_enable("cyclesafe::service", &Level::DEBUG));
        assert!(!f.would_enable("cyclesafe::access", &Level::ERROR));
        assert!(!f.would_enable("sqlx::query", &Level::INFO) && f.would_enable("sqlx::query", &Level::WARN));
        assert!(log_filter(Some("debug")).would_enable("cyclesafe", &Level::DEBUG));
        // What cannot be read, and nothing at all, log at info.
        for spec in [Some("[span]=debug"), Some("cyclesafe=loud"), Some(" , "), None] {
            let f = log_filter(spec);
            assert!(
                f.would_enable("cyclesafe", &Level::INFO) && !f.would_enable("cyclesafe", &Level::DEBUG),
                "{spec:?}"
            );
        }
    }
}
