//! `cyclesafe evaluate`: Table I on the held-out test events, stored as an evaluation run.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use super::comfort_step::{fingerprint, load_splits};
use super::policy_step::{load_policies, scenarios};
use crate::artifact::{self};
use crate::config::{ComfortMapSource, Config, ValueFunctionName};
use crate::eval::{EvalInputs, PassSettings, TableSettings, evaluate_with_table, yardsticks};
use crate::nav::{NavSettings, PolicyId, QFunction};
use crate::reach::{ReachProblem, ValueFunction};
use crate::store::Store;
use crate::store::evaluations;

/// Options of `cyclesafe evaluate`.
#[derive(Debug, Args)]
pub struct EvaluateArgs {
    /// Also write the per-event rows as CSV to this file.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Do not run: export the stored run with this id (to --csv, or standard output).
    #[arg(long, value_name = "RUN_ID")]
    pub export: Option<i64>,
    /// Run and print without storing the run.
    #[arg(long)]
    pub no_store: bool,
}

fn block_on<T>(f: impl std::future::Future<Output = Result<T>>) -> Result<T> {
    tokio::runtime::Builder::new_current_thread().enable_all().build()?.block_on(f)
}

/// The value functions of the configuration: nominal, and comfort when configured.
pub(crate) fn load_values(config: &Config) -> Result<(ValueFunction, Option<ValueFunction>)> {
    let dir = config.artifacts_dir();
    let nominal = artifact::load_value_function(dir, ValueFunctionName::Nominal, config)?.0;
    let comfort = match config.comfort.map {
        ComfortMapSource::None => None,
        _ => Some(artifact::load_value_function(dir, ValueFunctionName::Comfort, config)?.0),
    };
    Ok((nominal, comfort))
}

/// Runs `cyclesafe evaluate`.
pub fn run(config: &Config, args: &EvaluateArgs) -> Result<()> {
    let store_path = std::path::Path::new(&config.store.path);
    if let Some(run_id) = args.export {
        let rows = block_on(async {
            let store = Store::open(store_path).await?;
            let run = evaluations::get_run(&store, run_id).await?;
            let rows = evaluations::results(&store, run_id, None, false).await?;
            store.close().await;
            if run.is_none() {
                bail!("no evaluation run {run_id} in {}", store_path.display());
            }
            Ok(rows)
        })?;
        let csv = evaluations::to_csv(&rows)?;
        match &args.csv {
            Some(path) => {
                std::fs::write(path, csv).with_context(|| format!("writing {}", path.display()))?;
                println!("wrote {} rows of run {run_id} to {}", rows.len(), path.display());
            }
            None => print!("{csv}"),
        }
        return Ok(());
    }
    let started = Instant::now();
    let (nominal, comfort) = load_values(config)?;
    let splits = load_splits(config)?;
    let policies = load_policies(config, &fingerprint(&splits))?;
    if policies.is_empty() {
        bail!("no trained policies in {}; run `cyclesafe precompute`", config.artifacts_dir().display());
    }
    let [_, _, test] = splits;
    let nav = NavSettings::from_config(config);
    let test_set = scenarios(&test, &nav);
    if test_set.is_empty() {
        bail!("the store {} holds no test events; run `cyclesafe data ensure` first", store_path.display());
    }
    let scored_by = config.evaluation.scored_by;
    let own = |vf: ValueFunctionName| match vf {
        ValueFunctionName::Nominal => Some(&nominal),
        ValueFunctionName::Comfort => comfort.as_ref(),
    };
    let inputs = EvalInputs {
        scenarios: &test_set,
        nav: &nav,
        yardsticks: yardsticks(scored_by, &nominal, comfort.as_ref()).context("evaluation.scored_by")?,
        policies: policies
            .iter()
            .filter_map(|p| {
                let id = PolicyId { name: p.meta.name, seed: p.meta.seed };
                Some((id, &p.q as &dyn QFunction, own(p.meta.value_function)?))
            })
            .collect(),
        filter: (ReachProblem::from_config(config).vehicle, config.navigation.filter.epsilon),
        passes: PassSettings::from_config(&config.evaluation),
    };
    let loaded = started.elapsed().as_secs_f64();
    let bar = ProgressBar::new(100);
    bar.set_style(ProgressStyle::with_template("evaluate [{bar:40.cyan/blue}] {pos}% {msg}").expect("valid template"));
    let (evaluation, summary) =
        evaluate_with_table(&inputs, &TableSettings::from_config(&config.evaluation), |f, what| {
            bar.set_position((100.0 * f) as u64);
            bar.set_message(what.to_owned());
            std::ops::ControlFlow::Continue(())
        })?;
    bar.finish_and_clear();
    println!(
        "Table I on {} held-out test events: the human driver and {} training runs of each learned policy, scored by {}:\n",
        test_set.len(),
        summary.seeds,
        summary.tables.iter().map(|t| format!("V_{}", t.scored_by.as_str())).collect::<Vec<_>>().join(" and ")
    );
    print!("{}", summary.markdown);
    for m in &summary.missing {
        println!("(row {} missing: its policy is not trained)", m.as_str());
    }
    let stored = if args.no_store {
        None
    } else {
        let config_json = serde_json::to_value(config)?;
        Some(block_on(async {
            let store = Store::open(store_path).await?;
            let id = evaluations::save(&store, &config_json, scored_by, &summary, &evaluation.rows, None).await?;
            store.close().await;
            Ok(id)
        })?)
    };
    if let Some(path) = &args.csv {
        std::fs::write(path, evaluations::to_csv(&evaluation.rows)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("\nper-event rows: {}", path.display());
    }
    if let Some(id) = stored {
        println!(
            "\nstored as evaluation run {id} in {} (`cyclesafe evaluate --export {id}` for CSV, `cyclesafe plot event ID` for a picture)",
            store_path.display()
        );
    }
    println!(
        "evaluation wall time: {:.2} s ({:.2} s loading artifacts and events, {:.2} s running and scoring {} trajectories with the bootstrap, {:.2} s storing)",
        started.elapsed().as_secs_f64(),
        loaded,
        summary.wall_time_s,
        evaluation.rows.len(),
        started.elapsed().as_secs_f64() - loaded - summary.wall_time_s
    );
    Ok(())
}
