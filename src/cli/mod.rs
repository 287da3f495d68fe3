//! The command-line interface: one binary, one subcommand per job.

mod batch;
mod bench;
mod data;
mod evaluate;
mod export;
mod jobs;
mod output;
mod plot;
mod precompute;
mod progress;
mod query;
mod scene;
mod sets;
mod study;
mod worker;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};

use crate::config::Config;

/// cyclesafe: safe passing and following of cyclists (HJ reachability + comfort + DQN).
#[derive(Debug, Parser)]
#[command(name = "cyclesafe", version, about, long_about = None)]
pub struct Cli {
    /// Options shared by every subcommand.
    #[command(flatten)]
    pub global: GlobalArgs,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Options shared by every subcommand.
#[derive(Debug, Args)]
pub struct GlobalArgs {
    /// Configuration file laid over the defaults (only the keys it changes).
    #[arg(long, global = true, env = "CYCLESAFE_CONFIG")]
    pub config: Option<PathBuf>,
    /// Built-in profile: `default`, or `quick` (coarse grid, tiny budgets).
    #[arg(long, global = true, env = "CYCLESAFE_PROFILE")]
    pub profile: Option<String>,
    /// Override one key, e.g. `--set reachability.cfl=0.5` (repeatable; applied last).
    #[arg(long = "set", global = true, value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// How log lines are written to standard error: `text` (coloured only on a terminal) or
    /// `json` (one object per line).
    #[arg(long, global = true, env = "CYCLESAFE_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
    /// The store (`store.url`): sqlite://PATH or postgres://USER:PASSWORD@HOST:PORT/DATABASE.
    #[arg(long, global = true, env = "CYCLESAFE_STORE_URL", value_name = "URL", hide_env_values = true)]
    pub store_url: Option<String>,
    /// Where artifacts are shared (`artifacts.url`): s3://BUCKET/PREFIX (endpoint and
    /// credentials from the AWS_* variables) or file:///PATH; unset: the local folder alone.
    #[arg(long, global = true, env = "CYCLESAFE_ARTIFACTS_URL", value_name = "URL")]
    pub artifacts_url: Option<String>,
}

impl GlobalArgs {
    /// The effective configuration.
    pub fn load_config(&self) -> Result<Config> {
        let mut overrides = self.overrides.clone();
        if let Some(url) = &self.store_url {
            overrides.push(format!("store.url={}", toml::Value::String(url.clone())));
        }
        if let Some(url) = self.artifacts_url.as_ref().filter(|u| !u.trim().is_empty()) {
            overrides.push(format!("artifacts.url={}", toml::Value::String(url.clone())));
        }
        Ok(Config::load(self.profile.as_deref(), self.config.as_deref(), &overrides)?)
    }
}

/// The format of log lines.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line.
    Json,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Show or check the configuration.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Compute the artifacts: the nominal value function, and the comfort-aware one when a
    /// comfort map is configured. Up-to-date artifacts are kept.
    Precompute(precompute::PrecomputeArgs),
    /// Table I on the held-out test events: human driver, fisac19, ours and ours with the
    /// safety filter, with bootstrap confidence intervals; stored as an evaluation run.
    Evaluate(evaluate::EvaluateArgs),
    /// Cyclist events: generate, import, describe.
    #[command(subcommand)]
    Data(data::DataCommand),
    /// Serve the HTTP API: the precomputed artifact set, or, while it is computed, the part of it
    /// there is (the nominal value function at least; see `precompute --jobs`).
    Serve {
        /// Address to bind (default: service.bind); port 0 picks a free port.
        #[arg(long, env = "CYCLESAFE_BIND")]
        bind: Option<String>,
        /// Serve on an address other than loopback without a token (CYCLESAFE_TOKEN): anyone
        /// who reaches it may then submit and cancel jobs.
        #[arg(long, env = "CYCLESAFE_ALLOW_UNAUTHENTICATED")]
        allow_unauthenticated: bool,
    },
    /// Run jobs from the store (training, solves, sweeps, evaluations) without serving HTTP.
    Worker(worker::WorkerArgs),
    /// Queue jobs in the store and follow them.
    #[command(subcommand)]
    Jobs(jobs::JobsCommand),
    /// The published artifact sets: list them, or publish the artifacts folder.
    #[command(subcommand)]
    Sets(sets::SetsCommand),
    /// Print the OpenAPI document.
    Openapi,
    /// Query a value function at one state (prints JSON), or at every state of a CSV.
    Value(query::ValueArgs),
    /// Value a scene of several cyclists: each one's value, the critical one, the scene's
    /// value and whether their escapes conflict (prints JSON); or every scene of a CSV.
    Scene(scene::SceneArgs),
    /// Classify the comfort samples of a CSV with the comfort model.
    Classify(batch::ClassifyArgs),
    /// Recommend an action for every observation of a CSV.
    Recommend(batch::RecommendArgs),
    /// Draw pictures.
    #[command(subcommand)]
    Plot(plot::PlotCommand),
    /// Write artifacts in the formats other tools read.
    #[command(subcommand)]
    Export(export::ExportCommand),
    /// Benchmarks that print numbers.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Comparisons that retrain models under several settings and print a table.
    #[command(subcommand)]
    Study(study::StudyCommand),
    /// (Internal: a child of a server or worker.) Probe a user's policy model read from
    /// standard input; answer on standard output.
    #[command(hide = true)]
    ProbePolicy {
        /// The actions the contract's output has.
        #[arg(long)]
        actions: usize,
    },
    /// (Internal: a child of a server or worker.) Do a training job's work, the request read
    /// from standard input, progress and the end written to standard output.
    #[command(hide = true)]
    JobChild,
}

/// `cyclesafe config ...`.
#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Print the effective configuration as TOML.
    Show,
    /// Validate the configuration and say so.
    Check,
}

/// Runs a parsed command line, with one context (configuration, runtime, store) for the
/// whole process.
pub fn run(cli: Cli) -> Result<()> {
    let config = cli.global.load_config()?;
    if let Command::Config(c) = &cli.command {
        match c {
            ConfigCommand::Show => print!("{}", config.to_toml()),
            ConfigCommand::Check => println!("configuration is valid"),
        }
        return Ok(());
    }
    match &cli.command {
        Command::Openapi => {
            println!("{}", crate::service::openapi_json(&config));
            return Ok(());
        }
        Command::ProbePolicy { actions } => return crate::app::child::probe_policy_child(*actions),
        // Its configuration comes with its request.
        Command::JobChild => return crate::app::jobs::job_child(),
        _ => {}
    }
    let ctx = crate::app::Context::new(config)?;
    let ran = run_in(&ctx, cli.command);
    // A job still running on the blocking pool is not waited for: it left its job
    // `processing`, to be queued again (SQLite) or taken over once its lease expires.
    ctx.close(std::time::Duration::from_secs(1));
    ran
}

fn run_in(ctx: &crate::app::Context, command: Command) -> Result<()> {
    let config = ctx.config();
    match command {
        Command::Config(_) | Command::Openapi | Command::ProbePolicy { .. } | Command::JobChild => {
            unreachable!("answered without a context")
        }
        Command::Precompute(args) => precompute::run(ctx, &args),
        Command::Data(cmd) => data::run(ctx, &cmd),
        Command::Evaluate(args) => evaluate::run(ctx, &args),
        Command::Value(args) => query::run(config, &args),
        Command::Scene(args) => scene::run(config, &args),
        Command::Export(cmd) => export::run(config, &cmd),
        Command::Classify(args) => batch::classify(config, &args),
        Command::Recommend(args) => batch::recommend(config, &args),
        Command::Serve { bind, allow_unauthenticated } => {
            let bind = bind.unwrap_or_else(|| config.service.bind.clone());
            let token = crate::service::auth::token_from_env()?;
            crate::service::check_exposure(&bind, token.is_some(), allow_unauthenticated)?;
            ctx.block_on(crate::service::serve(config.clone(), &bind))
        }
        Command::Plot(cmd) => plot::run(ctx, &cmd),
        Command::Bench(cmd) => bench::run(ctx, &cmd),
        Command::Study(cmd) => study::run(ctx, &cmd),
        Command::Worker(args) => worker::run(ctx, &args),
        Command::Jobs(cmd) => jobs::run(ctx, &cmd),
        Command::Sets(cmd) => sets::run(ctx, &cmd),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn command_line_definition_is_consistent() {
        Cli::command().debug_assert();
    }
}
