//! `cyclesafe study ...`: comparisons that retrain models under several settings and print
//! a table, so that the choices docs/results.md reports can be rerun.

use anyhow::{Context, Result};
use clap::Subcommand;

use crate::comfort::train_comfort;
use crate::data::event::CyclistEvent;
use crate::reach::ValueFunctionName;

/// Studies.
#[derive(Debug, Subcommand)]
pub enum StudyCommand {
    /// The comfort model under several feature sets, mirroring, threshold rules,
    /// architectures and training lengths, beside the reference detectors (k-nearest-neighbour
    /// distance, isolation forest) trained on the same safe states; scored on the observed
    /// test states. Needs the nominal value function (`cyclesafe precompute`).
    Comfort {
        /// Run only the variants whose names contain one of these (comma-separated).
        #[arg(long, value_delimiter = ',')]
        only: Vec<String>,
        /// Autoencoder seeds per variant (from `comfort.autoencoder.seed` on).
        #[arg(long, default_value_t = 3)]
        seeds: u64,
    },
    /// DQN learners across seeds: for the learner the project started with and each candidate
    /// (Double DQN, Huber loss, n-step returns, a slower epsilon decay, target-network
    /// averaging, more steps, and all but the last two together),
    /// both policies trained with `dqn.seeds` seeds and run on the test events; prints the
    /// mean and spread over seeds of the validation return and of the test unsafe share
    /// (scored by `V_nominal`, the same yardstick for both policies). Needs the value
    /// functions (`cyclesafe precompute --values-only`). Writes no artifact.
    Learners {
        /// Run only the candidates whose names contain one of these (comma-separated).
        #[arg(long, value_delimiter = ',')]
        only: Vec<String>,
    },
    /// The HJ safety filter's promise: how far `V` falls in one step under the best action,
    /// then, for each value function, the filtered AV over a random policy and over the
    /// learned policy rewarded with it, driven against the worst-case cyclist the filter
    /// predicts and against the cyclist's best reply to the chosen action, from states drawn
    /// across the grid, near the margin and at the edges (speeds near 0, the grid's ends),
    /// and against the recorded cyclists of the test events: how many runs reach `V <= 0`
    /// or collide, how many leave the grid, and why. Needs the artifacts.
    Filter {
        /// Runs per row against each simulated cyclist.
        #[arg(long, default_value_t = 1000)]
        runs: usize,
        /// Length of each run [s].
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Seed of the starting states and of the random policy.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scenes instead: runs from scenes of two to four cyclists (in line, abreast, one on
        /// each side, anywhere) with every cyclist's V above the margin, against every
        /// cyclist at once (docs/model.md section 5a).
        #[arg(long)]
        scenes: bool,
    },
}

/// The learner the project started with: MSE, the target copied every 1000 updates, one-step
/// targets (epsilon over 60k steps, a 200k budget, as configured).
pub(crate) const LEARNER_START: &[&str] =
    &["dqn.double=false", "dqn.loss=\"mse\"", "dqn.n_step=1", "dqn.target_tau=0.0"];

/// The DQN candidates, each a change to [`LEARNER_START`].
const LEARNER_VARIANTS: &[Variant] = &[
    Variant { name: "start: MSE, target copied every 1000 updates, 1-step", overrides: &[] },
    Variant { name: "Double DQN", overrides: &["dqn.double=true"] },
    Variant { name: "Huber loss", overrides: &["dqn.loss=\"huber\""] },
    Variant { name: "3-step returns", overrides: &["dqn.n_step=3"] },
    Variant { name: "epsilon over 150k steps", overrides: &["dqn.epsilon_decay_steps=150000"] },
    Variant { name: "target averaging (tau 0.005)", overrides: &["dqn.target_tau=0.005"] },
    Variant { name: "400k budget, patience 12", overrides: &["dqn.max_steps=400000", "dqn.patience=12"] },
    Variant {
        name: "Double + Huber + 3-step + averaging: the default",
        overrides: &["dqn.double=true", "dqn.loss=\"huber\"", "dqn.n_step=3", "dqn.target_tau=0.005"],
    },
];

/// A named set of configuration overrides.
struct Variant {
    name: &'static str,
    overrides: &'static [&'static str],
}

/// The raw features of the paper.
const RAW: &str = "comfort.features=[\"dx\", \"dv\", \"dy\", \"da\"]";
/// The first network tried: 4-16-8-3-8-16-4.
const SMALL: &str = "comfort.autoencoder.encoder=[16, 8, 3]";
/// The default training length, spelled out where a variant also changes the network.
const SHORT: &str = "comfort.autoencoder.epochs=40";

/// The comfort variants: from the paper's set-up to the default one step at a time, then
/// one change at a time from the default.
const COMFORT_VARIANTS: &[Variant] = &[
    Variant {
        name: "paper: (dx, dv, dy, da), 16-8-3, 40 epochs, threshold on all states",
        overrides: &[RAW, SMALL, SHORT, "comfort.mirror=false", "comfort.threshold.states=\"all\""],
    },
    Variant { name: "+ threshold on observed states", overrides: &[RAW, SMALL, SHORT, "comfort.mirror=false"] },
    Variant { name: "+ mirrored in dy", overrides: &[RAW, SMALL, SHORT] },
    Variant {
        name: "(dx, dv, abs-dy, da)",
        overrides: &["comfort.features=[\"dx\", \"dv\", \"abs-dy\", \"da\"]", SMALL, SHORT],
    },
    Variant {
        name: "(dx, dv, dy, da, closing-rate)",
        overrides: &["comfort.features=[\"dx\", \"dv\", \"dy\", \"da\", \"closing-rate\"]", SMALL, SHORT],
    },
    Variant {
        name: "(dx, dv, dy, da, range, closing-rate)",
        overrides: &["comfort.features=[\"dx\", \"dv\", \"dy\", \"da\", \"range\", \"closing-rate\"]", SMALL, SHORT],
    },
    Variant { name: "(range, closing-rate, abs-dy, dv, da)", overrides: &[SMALL, SHORT] },
    Variant { name: "+ wider (64-32-3): the default", overrides: &[] },
    Variant { name: "default, 200 epochs", overrides: &["comfort.autoencoder.epochs=200"] },
    Variant { name: "default, one network (no restarts)", overrides: &["comfort.autoencoder.restarts=1"] },
    Variant { name: "default, code of 2", overrides: &["comfort.autoencoder.encoder=[64, 32, 2]"] },
    Variant { name: "default, no synthetic states", overrides: &["comfort.augmentation.copies=0"] },
    Variant { name: "default, 4 synthetic copies", overrides: &["comfort.augmentation.copies=4"] },
    Variant {
        name: "default, threshold at 5 % false positives",
        overrides: &["comfort.threshold.rule=\"false-positive-rate\""],
    },
];

/// Runs `cyclesafe study ...`.
pub fn run(ctx: &crate::app::Context, cmd: &StudyCommand) -> Result<()> {
    match cmd {
        StudyCommand::Comfort { only, seeds } => study_comfort(ctx, only, *seeds),
        StudyCommand::Learners { only } => study_learners(ctx, only),
        StudyCommand::Filter { runs, seconds, seed, scenes: false } => study_filter(ctx, *runs, *seconds, *seed),
        StudyCommand::Filter { runs, seconds, seed, scenes: true } => study_filter_scenes(ctx, *runs, *seconds, *seed),
    }
}

fn study_filter(ctx: &crate::app::Context, runs: usize, seconds: f64, seed: u64) -> Result<()> {
    let config = ctx.config();
    use crate::app::filter_check::{FilterCheck, check_filter};
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= 600.0) {
        anyhow::bail!("--seconds must be in (0, 600], got {seconds}");
    }
    let artifacts = crate::app::Artifacts::load(config, None)?;
    let splits = ctx.splits()?;
    let nav = crate::nav::NavSettings::from_config(config);
    let test = crate::app::scenarios(&splits[2], &nav);
    let check = FilterCheck { runs, seconds, seed, ..FilterCheck::default() };
    let report = check_filter(config, &artifacts, &test, &check)?;
    println!(
        "HJ safety filter, margin {} m, backup followed for {} s, runs of {} steps ({} s); simulated runs start with V > margin \
         where the filter's backup keeps V above the margin (`not certified`: drawn starts with V > margin where it does not)",
        report.margin,
        config.navigation.filter.lookahead,
        report.steps,
        report.steps as f64 * nav.dt,
    );
    for (name, game, horizon, converged) in &report.values {
        let solved = match converged {
            Some(true) => format!("converged at {horizon} s"),
            Some(false) => format!("NOT converged by its cap of {horizon} s"),
            None => format!("to a fixed horizon of {horizon} s"),
        };
        println!("V_{}: game {game}, solved {solved}", name.as_str());
    }
    for (name, d) in &report.drops {
        println!(
            "one-step drop of V_{} under the best action against the worst-case cyclist ({} states with 0 < V <= 1 m): \
             max {:.3} m (at dx {:.1}, dv {:.1}, dy {:.2}, speed {:.1} m/s), 99th percentile {:.3} m",
            name.as_str(),
            d.measured,
            d.max,
            d.at.0[0],
            d.at.0[1],
            d.at.0[2],
            d.at.1,
            d.p99
        );
    }
    print_filter_rows(&report);
    print_filter_failures(&report);
    Ok(())
}

/// `cyclesafe study filter --scenes`: the filter's promise in scenes, one row per filter,
/// policy, kind of scene and adversary.
fn study_filter_scenes(ctx: &crate::app::Context, runs: usize, seconds: f64, seed: u64) -> Result<()> {
    use crate::app::filter_check::{FilterCheck, check_filter_scenes};
    let config = ctx.config();
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= 600.0) {
        anyhow::bail!("--seconds must be in (0, 600], got {seconds}");
    }
    let artifacts = crate::app::Artifacts::load(config, None)?;
    let check = FilterCheck { runs, seconds, seed, ..FilterCheck::default() };
    let rows = check_filter_scenes(config, &artifacts, &check)?;
    println!(
        "HJ safety filter in scenes, margin {} m, runs of {seconds} s from scenes with every V(s_i) above the margin, every \
         cyclist playing the adversary at once (worst-case: its own pairwise d*, uncoordinated; best-reply: its best \
         corner one step ahead, which for the scene's minimum is also the coordinated one-step search); `flagged`: a \
         conflict was flagged at some step before the run failed (or at all, for runs that did not)",
        config.navigation.filter.margin
    );
    println!();
    println!(
        "| filter by | policy underneath | scenes | cyclists play | runs | reached min V <= 0 | collisions | failed, flagged before | flagged runs | flagged at the start | left the grid | interventions per run | smallest V [m] |"
    );
    println!("|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for row in &rows {
        let s = &row.summary;
        println!(
            "| V_{} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1} | {:.3} |",
            row.value_function.as_str(),
            row.underneath,
            row.starts.as_str(),
            row.adversary.as_str(),
            s.runs,
            s.unsafe_runs,
            s.collisions,
            s.failed_with_flag,
            s.flagged_runs,
            s.flagged_at_start,
            s.left_grid,
            s.interventions_per_run,
            s.min_value
        );
    }
    Ok(())
}

/// The study's table, one row per filter, policy, cyclist and kind of start, and what the
/// recorded cyclists' rows say of the boxes.
fn print_filter_rows(report: &crate::app::filter_check::FilterCheckReport) {
    println!();
    println!(
        "| filter by | policy underneath | cyclist | starts | runs | not certified | reached V <= 0 | collisions | left the grid | V <= 0 on the grid | promise broken | interventions per run | smallest V [m] |"
    );
    println!("|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for row in &report.rows {
        let s = &row.summary;
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1} | {:.3} |",
            if row.filtered {
                format!("V_{}", row.value_function.as_str())
            } else {
                format!("none (V_{} scores)", row.value_function.as_str())
            },
            row.underneath,
            row.adversary.map_or("recorded (test events)", |a| a.as_str()),
            row.starts.map_or("the events'", |s| s.as_str()),
            s.runs,
            row.uncertified_starts.map_or("-".to_owned(), |n| n.to_string()),
            s.unsafe_runs,
            s.collisions,
            s.left_grid,
            s.unsafe_on_grid,
            s.broken_promises,
            s.interventions_per_run,
            s.min_value
        );
    }
    println!();
    for row in report.rows.iter().filter(|r| r.adversary.is_none() && r.filtered) {
        let s = &row.summary;
        println!(
            "V_{} / {} on the recorded cyclists: {} of {} runs keep the cyclist inside the game's boxes throughout, {} of them collided; \
             {:.2} % of the recorded cyclist states lie outside the boxes (the promise does not cover them)",
            row.value_function.as_str(),
            row.underneath,
            s.within_boxes,
            s.runs,
            s.within_boxes_collisions,
            s.outside_boxes_percent
        );
    }
}

/// The filtered runs that reached `V <= 0` or collided, by cause.
fn print_filter_failures(report: &crate::app::filter_check::FilterCheckReport) {
    use crate::nav::invariance::Cause;
    let failures: Vec<_> =
        report.rows.iter().filter(|r| r.filtered).flat_map(|r| r.failures.iter().map(move |f| (r, f))).collect();
    if failures.is_empty() {
        println!("\nno filtered run reached V <= 0 or collided");
        return;
    }
    println!("\nfiltered runs that reached V <= 0 or collided (the first 20 per row), by cause:");
    for cause in Cause::ALL {
        let n = failures.iter().filter(|(_, f)| f.cause == Some(cause)).count();
        if n > 0 {
            println!("  {n} x {}", cause.describe());
        }
    }
    for (row, f) in failures.iter().take(40) {
        println!(
            "  V_{} / {} / {}: from (dx {:.2}, dv {:.2}, dy {:.2}) at {:.1} m/s, V <= 0 after step {}, collided {}, left the grid {}, smallest V {:.3} m: {:?}",
            row.value_function.as_str(),
            row.underneath,
            row.adversary.map_or("recorded", |a| a.as_str()),
            f.start[0],
            f.start[1],
            f.start[2],
            f.speed,
            f.first_unsafe.map_or("-".to_owned(), |k| k.to_string()),
            f.collided,
            f.left_grid,
            f.min_value,
            f.cause.unwrap_or(Cause::Discretisation)
        );
    }
}

fn study_comfort(ctx: &crate::app::Context, only: &[String], seeds: u64) -> Result<()> {
    let config = ctx.config();
    let nominal = crate::app::LoadedValue::load(config, ValueFunctionName::Nominal)
        .map(|v| v.value)
        .context("the study needs the nominal value function; run `cyclesafe precompute` first")?;
    let splits = ctx.splits()?;
    let refs = |i: usize| -> Vec<&CyclistEvent> { splits[i].iter().map(|e| &e.event).collect() };
    let (train, validation, test) = (refs(0), refs(1), refs(2));
    let seed0 = config.comfort.autoencoder.seed;
    println!(
        "comfort model variants on the observed test states: F1 at the threshold chosen on the validation split, the \
         F1 ceiling over all thresholds (best) and ROC AUC; autoencoder: mean [min, max] over {} base seeds from \
         {seed0} (each with its restarts); the references (trained on the same safe states) do not depend on the seed",
        seeds.max(1)
    );
    println!(
        "| variant | autoencoder F1 | best F1 | ROC AUC | kNN F1 | best F1 | ROC AUC | isolation forest F1 | best F1 | ROC AUC |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for v in COMFORT_VARIANTS.iter().filter(|v| only.is_empty() || only.iter().any(|o| v.name.contains(o.as_str()))) {
        let base = config.with_overrides(v.overrides).with_context(|| format!("variant `{}`", v.name))?;
        let mut ae = Vec::new();
        let mut references = String::new();
        // Base seeds far enough apart that the restarts of one never reuse another's.
        let stride = base.comfort.autoencoder.restarts.max(1) as u64;
        for k in 0..seeds.max(1) {
            let seed = format!("comfort.autoencoder.seed={}", seed0 + k * stride);
            let c = base.with_overrides(&[&seed])?;
            let trained = train_comfort(&c.comfort, &nominal, &train, &validation, &test, |_, _, _| {})?;
            let r = &trained.report;
            ae.push(r.detectors[0].test_observed);
            if k == 0 {
                references = r.detectors[1..]
                    .iter()
                    .map(|d| {
                        format!(
                            "{:.3} | {:.3} | {:.3}",
                            d.test_observed.f1, d.test_observed.best_f1, d.test_observed.roc_auc
                        )
                    })
                    .collect::<Vec<_>>()
                    .join(" | ");
            }
        }
        let stat = |f: fn(&crate::comfort::metrics::ClassifierMetrics) -> f64| {
            let x: Vec<f64> = ae.iter().map(f).collect();
            let mean = x.iter().sum::<f64>() / x.len() as f64;
            let (lo, hi) = x.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| (l.min(v), h.max(v)));
            format!("{mean:.3} [{lo:.3}, {hi:.3}]")
        };
        println!(
            "| {} | {} | {} | {} | {references} |",
            v.name,
            stat(|m| m.f1),
            stat(|m| m.best_f1),
            stat(|m| m.roc_auc)
        );
    }
    Ok(())
}

/// Mean and sample standard deviation.
fn mean_sd(x: &[f64]) -> (f64, f64) {
    let n = x.len().max(1) as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

fn study_learners(ctx: &crate::app::Context, only: &[String]) -> Result<()> {
    let config = ctx.config();
    use crate::eval::{EvalInputs, EvalPolicy, PassSettings, evaluate};
    use crate::nav::{NavSettings, PolicyId, PolicyName, QFunction, training_seeds};
    let values = crate::app::ValueFunctions::load(config)
        .context("the study needs the value functions; run `cyclesafe precompute --values-only` first")?;
    let splits = ctx.splits()?;
    let nav = NavSettings::from_config(config);
    let sets = crate::app::policies::TrainingSets::new(config, &splits)?;
    let test = crate::app::scenarios(&splits[2], &nav);
    println!(
        "DQN learners over {} seeds from {} per policy: validation return of the kept network and of the last \
         evaluation, and the kept networks' unsafe share on the {} test events scored by V_nominal; mean +- standard \
         deviation over seeds [min, max]",
        config.dqn.seeds,
        config.dqn.seed,
        test.len()
    );
    println!(
        "| learner | policy | kept validation return | last validation return | test unsafe states [%] | goal reached [%] | env steps | wall [s] |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|");
    let start = config.with_overrides(LEARNER_START)?;
    for v in LEARNER_VARIANTS.iter().filter(|v| only.is_empty() || only.iter().any(|o| v.name.contains(o.as_str()))) {
        let c = start.with_overrides(v.overrides).with_context(|| format!("candidate `{}`", v.name))?;
        let mut runs = Vec::new();
        for name in PolicyName::ALL {
            let value = &values
                .get(name.value_function())
                .with_context(|| format!("`{}` needs the {} value function", name.as_str(), name.value_function()))?
                .value;
            runs.extend(training_seeds(&c.dqn).map(|seed| (PolicyId { name, seed }, value)));
        }
        let started = std::time::Instant::now();
        let terminal = super::progress::Terminal::new(&c);
        let report = |p: crate::app::progress::Progress<'_>| terminal.show(p);
        let trained = crate::app::policies::train_runs(&c, &sets, &runs, &report);
        let wall = started.elapsed().as_secs_f64();
        for name in PolicyName::ALL {
            let mut kept = Vec::new();
            let mut last = Vec::new();
            let mut unsafe_share = Vec::new();
            let mut goals = Vec::new();
            let mut steps = Vec::new();
            for ((id, value), result) in runs.iter().zip(&trained) {
                if id.name != name {
                    continue;
                }
                let t = match result {
                    Ok(t) => t,
                    Err(e) => anyhow::bail!("{e:#}"),
                };
                kept.push(t.summary.best_validation_return);
                last.push(t.curve.last().map_or(f64::NAN, |p| p.validation_return));
                steps.push(t.summary.env_steps as f64);
                let inputs = EvalInputs {
                    scenarios: &test,
                    nav: &nav,
                    yardsticks: vec![(ValueFunctionName::Nominal, &values.nominal.value)],
                    policies: vec![(*id, &t.net as &dyn QFunction, *value)],
                    custom: Vec::new(),
                    filter: crate::app::recommend::filter_settings(&c, &nav),
                    passes: PassSettings::from_config(&c.evaluation),
                };
                let e = evaluate(&inputs, |_, _| std::ops::ControlFlow::Continue(()))?;
                let rows: Vec<_> = e.rows.iter().filter(|r| r.policy == EvalPolicy::from(name)).collect();
                let (u, n): (usize, usize) =
                    rows.iter().fold((0, 0), |(u, n), r| (u + r.scores[0].unsafe_steps, n + r.steps));
                unsafe_share.push(100.0 * u as f64 / n.max(1) as f64);
                goals.push(100.0 * rows.iter().filter(|r| r.goal_reached).count() as f64 / rows.len().max(1) as f64);
            }
            let show = |x: &[f64], digits: usize| {
                let (m, sd) = mean_sd(x);
                let (lo, hi) = x.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| (l.min(v), h.max(v)));
                format!("{m:.digits$} +- {sd:.digits$} [{lo:.digits$}, {hi:.digits$}]")
            };
            println!(
                "| {} | {} | {} | {} | {} | {} | {:.0} | {wall:.0} |",
                v.name,
                name.as_str(),
                show(&kept, 2),
                show(&last, 2),
                show(&unsafe_share, 1),
                show(&goals, 0),
                mean_sd(&steps).0
            );
        }
    }
    Ok(())
}
