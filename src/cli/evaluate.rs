//! `cyclesafe evaluate`: Table I on the held-out test events, stored as an evaluation run.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::app::fingerprint;
use crate::app::{Artifacts, Contestants, evaluate_test_events};
use crate::data::scene::SceneKind;
use crate::nav::NavSettings;
use crate::store::evaluations;
use crate::store::evaluations::RunOrigin;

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
    /// Also score a policy of your own: NAME=FILE, an ONNX file with input `observation`
    /// [batch, 7] (the normalised observation) and output [batch, 35] with the default
    /// actions (a score per action, the largest taken); repeatable, up to 8. It gets a row
    /// of Table I and its differences against human, fisac19 and ours.
    #[arg(
        long = "policy",
        value_name = "NAME=FILE",
        value_parser = crate::app::custom_policy::parse_named_file,
        conflicts_with = "export"
    )]
    pub policies: Vec<(String, PathBuf)>,
    /// Evaluate over the test split's scenes (docs/model.md section 5a) instead of its
    /// events: one row per scene, every cyclist of it replayed, the policy acting on the
    /// critical cyclist, the filter deciding for all of them, every score on the scene's
    /// value (the smallest over its cyclists); Table I over all scenes, then per scene kind.
    /// Not stored (the store's runs are Table I over events).
    #[arg(long, conflicts_with = "export")]
    pub scenes: bool,
    /// With --scenes: draw Figure 2 for a scene of several cyclists (the one the human
    /// driver spent most states unsafe in) to this file (.png or .svg).
    #[arg(long, value_name = "FILE", requires = "scenes")]
    pub figure: Option<PathBuf>,
}

/// The users' policies `--policy` names, read (never the store's own files), checked and
/// probed in a child as a job's are.
fn load_policies(
    ctx: &crate::app::Context,
    named: &[(String, PathBuf)],
    nav: &NavSettings,
) -> Result<Vec<crate::app::CustomPolicy>> {
    let guard = crate::app::user_files::ImportRoots::store_only(ctx.config());
    let mut files = Vec::with_capacity(named.len());
    for (name, path) in named {
        let given = path.display().to_string();
        let file = guard.open_anywhere(path).map_err(|e| anyhow::anyhow!("policy {name}: {e}"))?;
        files.push(
            crate::app::custom_policy::PolicyFile::read(name, &given, file, nav.actions.len())
                .map_err(anyhow::Error::msg)?,
        );
    }
    let limits = crate::app::child::Limits::probe(ctx.config());
    ctx.block_on(crate::app::CustomPolicy::load_all(files, nav, limits)).map_err(anyhow::Error::msg)
}

/// `cyclesafe evaluate --export RUN_ID`: the stored run's rows as CSV.
fn export(ctx: &crate::app::Context, args: &EvaluateArgs, run_id: i64) -> Result<()> {
    let store_url = &ctx.config().store.url;
    let rows = ctx.block_on(async {
        let store = ctx.store().await?;
        let run = evaluations::get_run(store, run_id).await?;
        let rows = crate::app::run_rows(store, run_id, None, false).await?;
        if run.is_none() {
            bail!("no evaluation run {run_id} in {}", store_url);
        }
        Ok(rows)
    })?;
    let csv = crate::eval::to_csv(&rows)?;
    match &args.csv {
        Some(path) => {
            let written = super::output::write_output(path, |out| Ok(out.write_all(csv.as_bytes())?))?;
            println!("wrote {} rows of run {run_id} to {written}", rows.len());
        }
        None => print!("{csv}"),
    }
    Ok(())
}

/// Runs `cyclesafe evaluate`.
pub fn run(ctx: &crate::app::Context, args: &EvaluateArgs) -> Result<()> {
    let config = ctx.config();
    let store_url = &config.store.url;
    if let Some(run_id) = args.export {
        return export(ctx, args, run_id);
    }
    let started = Instant::now();
    let nav = NavSettings::from_config(config);
    let custom = load_policies(ctx, &args.policies, &nav)?;

    let splits = ctx.splits()?;
    let artifacts = Artifacts::load(config, Some(&fingerprint(&splits)))?;
    let artifact_set = artifacts.set();
    let Artifacts { values, policies, .. } = artifacts;
    let [_, _, test] = splits;
    let scored_by = config.evaluation.scored_by;
    let loaded = started.elapsed().as_secs_f64();
    let bar = ProgressBar::new(100);
    bar.set_style(ProgressStyle::with_template("evaluate [{bar:40.cyan/blue}] {pos}% {msg}").expect("valid template"));
    let progress = |f: f64, what: &str| {
        bar.set_position((100.0 * f) as u64);
        bar.set_message(what.to_owned());
        std::ops::ControlFlow::Continue(())
    };
    let runs = Contestants { trained: policies.iter().collect(), custom: &custom };
    if args.scenes {
        let scenes = crate::app::split_scenes(&test, &nav);
        if let Some(path) = &args.figure {
            if crate::plot::ImageFormat::from_path(path).is_none() {
                bail!("--figure {}: the file name must end in .png or .svg", path.display());
            }
            if !scenes.iter().any(|(s, _)| s.cyclist_count() > 1) {
                bail!(NO_SCENE);
            }
        }
        let scenarios: Vec<_> = scenes.iter().map(|(s, _)| s.clone()).collect();
        let (evaluation, summary) =
            crate::app::evaluate_scenarios(config, &nav, &values, runs, &scenarios, scored_by, progress)?;
        bar.finish_and_clear();
        return report_scenes(config, args, &scenes, &evaluation, &summary);
    }
    let (evaluation, summary) = evaluate_test_events(config, &nav, &values, runs, &test, scored_by, progress)?;
    bar.finish_and_clear();
    let yours: Vec<&str> = custom.iter().map(|p| p.label.as_str()).collect();
    let runs = format!("{} training runs of each learned policy", summary.seeds);
    let who = if yours.is_empty() {
        format!("the human driver and {runs}")
    } else {
        format!("the human driver, {runs} and your {}", yours.join(", "))
    };
    println!(
        "Table I on {} held-out test events: {who}, scored by {}:\n",
        summary.events,
        summary.tables.iter().map(|t| format!("V_{}", t.scored_by.as_str())).collect::<Vec<_>>().join(" and ")
    );
    print!("{}", summary.markdown);
    for m in &summary.missing {
        println!("(row {} missing: its policy is not trained)", m.as_str());
    }
    let stored = if args.no_store {
        None
    } else {
        let mut config_json = serde_json::to_value(config)?;
        if !custom.is_empty()
            && let Some(o) = config_json.as_object_mut()
        {
            o.insert("custom_policies".into(), crate::app::CustomPolicy::recorded(&custom));
        }
        let origin = RunOrigin { artifact_set: Some(&artifact_set.id), job: None, produced_by: "cyclesafe evaluate" };
        Some(ctx.block_on(async {
            let store = ctx.store().await?;
            anyhow::Ok(crate::app::save_run(store, &config_json, scored_by, &summary, &evaluation.rows, origin).await?)
        })?)
    };
    if let Some(path) = &args.csv {
        let csv = crate::eval::to_csv(&evaluation.rows)?;
        let written = super::output::write_output(path, |out| Ok(out.write_all(csv.as_bytes())?))?;
        println!("\nper-event rows: {written}");
    }
    if let Some(id) = stored {
        println!(
            "\nstored as evaluation run {id} in {} (`cyclesafe evaluate --export {id}` for CSV, `cyclesafe plot event ID` for a picture)",
            store_url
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

const NO_SCENE: &str =
    "the test split has no scene of several cyclists to draw (the `scenes` profile has: --config config/scenes.toml)";

/// Prints Table I over the test scenes, then per scene kind under the run's yardstick, and
/// writes the rows and the figure `args` ask for.
fn report_scenes(
    config: &crate::config::Config,
    args: &EvaluateArgs,
    scenes: &[(crate::nav::Scenario, SceneKind)],
    evaluation: &crate::eval::Evaluation,
    summary: &crate::eval::RunSummary,
) -> Result<()> {
    let several = scenes.iter().filter(|(s, _)| s.cyclist_count() > 1).count();
    let cyclists: usize = scenes.iter().map(|(s, _)| s.cyclist_count()).sum();
    println!(
        "Table I on {} held-out test scenes ({several} of several cyclists, {cyclists} cyclists), {} training runs of each learned policy, every state scored on the scene's value (the smallest over its cyclists):\n",
        summary.events, summary.seeds
    );
    print!("{}", summary.markdown);
    print!("{}", kind_table(config, scenes, &evaluation.rows));
    if let Some(path) = &args.csv {
        let csv = crate::eval::to_csv(&evaluation.rows)?;
        let written = super::output::write_output(path, |out| Ok(out.write_all(csv.as_bytes())?))?;
        println!("\nper-scene rows (each scene under its first event's id): {written}");
    }
    if let Some(path) = &args.figure {
        let id = scene_figure(config, scenes, evaluation, path)?;
        println!("Figure 2 for scene of event {id}: {}", path.display());
    }
    Ok(())
}

/// Draws Figure 2 for the scene of several cyclists the human driver spent most states
/// unsafe in (the first among equals); returns its first event's id.
fn scene_figure(
    config: &crate::config::Config,
    scenes: &[(crate::nav::Scenario, SceneKind)],
    evaluation: &crate::eval::Evaluation,
    path: &std::path::Path,
) -> Result<i64> {
    let unsafe_steps = |id: i64| {
        evaluation
            .rows
            .iter()
            .find(|r| r.event_id == id && r.policy == crate::eval::EvalPolicy::Human)
            .and_then(|r| r.scores.first())
            .map_or(0, |s| s.unsafe_steps)
    };
    let Some((scenario, kind)) = scenes
        .iter()
        .filter(|(s, _)| s.cyclist_count() > 1 && s.event_id.is_some())
        .max_by_key(|(s, _)| (unsafe_steps(s.event_id.unwrap_or(-1)), std::cmp::Reverse(s.event_id)))
    else {
        bail!(
            "the test split has no scene of several cyclists (the `scenes` profile has: --config config/scenes.toml)"
        );
    };
    let id = scenario.event_id.unwrap_or(-1);
    let rows: Vec<_> = evaluation.rows.iter().filter(|r| r.event_id == id).cloned().collect();
    let rows = crate::plot::event::one_run_per_policy(rows, |p| {
        p.policy().and_then(|name| crate::app::best_seed(config, name))
    });
    let picture = crate::plot::event::EventPicture {
        title: format!("Scene of event {id}: {} cyclists, {}", scenario.cyclist_count(), kind.as_str()),
        road: scenario.road,
        goal_x: scenario.goal_x,
        rows: &rows,
        others: scenario.tracks().split_off(1),
    };
    crate::plot::event::render_event(path, &picture)?;
    Ok(id)
}

/// Table I's policy rows per scene kind, scored by `evaluation.scored_by` (the +filter rows
/// filtered by it too), with their 95 % bootstrap intervals over that kind's scenes and the
/// seeds.
fn kind_table(
    config: &crate::config::Config,
    scenes: &[(crate::nav::Scenario, SceneKind)],
    rows: &[crate::eval::EventRow],
) -> String {
    let settings = crate::eval::TableSettings::from_config(&config.evaluation);
    let by = config.evaluation.scored_by;
    let kind_of: std::collections::HashMap<i64, SceneKind> =
        scenes.iter().filter_map(|(s, k)| Some((s.event_id?, *k))).collect();
    let e = |x: &crate::eval::table::Estimate, digits: usize| {
        format!("{:.digits$} [{:.digits$}, {:.digits$}]", x.estimate, x.lo, x.hi)
    };
    let mut out = format!(
        "\nPer scene kind, scored by V_{} (95 % intervals over that kind's scenes and the seeds):\n\n\
         | scenes | policy | safety factor [m] | unsafe states [%] | collisions | goal reached | filter interventions per scene |\n\
         |---|---|---:|---:|---:|---:|---:|\n",
        by.as_str()
    );
    for kind in SceneKind::ALL {
        let of_kind: Vec<crate::eval::EventRow> = rows
            .iter()
            .filter(|r| kind_of.get(&r.event_id) == Some(&kind) && r.filtered_by.is_none_or(|f| f == by))
            .cloned()
            .collect();
        let count = scenes.iter().filter(|(_, k)| *k == kind).count();
        if of_kind.is_empty() {
            continue;
        }
        let table = crate::eval::table::bootstrap_table(&of_kind, by, &settings);
        for r in &table.rows {
            let interventions = if r.policy.is_filtered() {
                format!("{:.2}", r.filter_interventions / r.events.max(1) as f64)
            } else {
                "-".to_owned()
            };
            out.push_str(&format!(
                "| {} ({count}) | {} | {} | {} | {} | {} | {interventions} |\n",
                kind.as_str(),
                r.policy.as_str(),
                e(&r.safety_factor, 2),
                e(&r.unsafe_percent, 1),
                e(&r.collisions, 1),
                e(&r.goal_reached, 2),
            ));
        }
    }
    out
}
