//! How the command line shows the progress of the long use cases: progress bars on a
//! terminal (indicatif hides them elsewhere) and one summary line per artifact.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Mutex;

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

use crate::app::progress::{ExtraUnsafeReport, Progress, TrainingPlan};
use crate::artifact::policy_artifact::{self, PolicyMeta};
use crate::artifact::{self, ComfortModelMeta, ValueFunctionMeta};
use crate::comfort::ComfortMapReport;
use crate::comfort::dataset::DangerShare;
use crate::config::Config;
use crate::nav::PolicyId;
use crate::nav::dqn::CurvePoint;
use crate::reach::compare::ExtraUnsafe;
use crate::reach::sets::{REGION_AXES, Region};
use crate::reach::{ReachProblem, ValueFunctionName};

/// The bars on screen.
#[derive(Default)]
struct Bars {
    solver: Option<ProgressBar>,
    comfort: Option<ProgressBar>,
    spinner: Option<ProgressBar>,
    overall: Option<ProgressBar>,
    runs: HashMap<usize, ProgressBar>,
}

/// Draws [`Progress`] on the terminal.
pub struct Terminal {
    multi: MultiProgress,
    bars: Mutex<Bars>,
    max_steps: u64,
}

fn style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template).expect("the progress templates are valid").progress_chars("=> ")
}

impl Terminal {
    /// A terminal view for the runs of `config`.
    pub fn new(config: &Config) -> Self {
        Self { multi: MultiProgress::new(), bars: Mutex::default(), max_steps: config.dqn.max_steps as u64 }
    }

    /// Shows one report.
    pub fn show(&self, p: Progress<'_>) {
        let mut bars = self.bars.lock().expect("no panic while drawing");
        match p {
            Progress::Started(problem) => started(problem),
            Progress::Solving { name, step, steps, time, change } => {
                let bar = bars.solver.get_or_insert_with(|| solver_bar(name));
                bar.set_length(steps as u64);
                bar.set_position(step as u64);
                bar.set_message(format!(
                    "tau {time:.1} s{}",
                    change.map_or(String::new(), |c| format!(", change {c:.1e} m"))
                ));
            }
            Progress::Solved(_) => finish(bars.solver.take()),
            Progress::Value { dir, meta, fresh } => value_line(dir, meta, fresh),
            Progress::Observed { share, events } => observed_line(share, events),
            Progress::ComfortEpoch { epoch, epochs, loss } => {
                let bar = bars.comfort.get_or_insert_with(|| {
                    let bar = ProgressBar::new(epochs as u64);
                    bar.set_style(style("  comfort [{bar:40.cyan/blue}] epoch {pos}/{len} {msg} {elapsed_precise}"));
                    bar
                });
                bar.set_position(epoch as u64);
                bar.set_message(format!("loss {loss:.4}"));
            }
            Progress::ComfortModel { dir, meta, fresh } => {
                finish(bars.comfort.take());
                comfort_lines(dir, meta, fresh);
            }
            Progress::ClassifyingZone(true) => {
                let spinner = ProgressBar::new_spinner();
                spinner.set_message("comfort map: classifying the interaction zone through ONNX Runtime");
                spinner.enable_steady_tick(std::time::Duration::from_millis(200));
                bars.spinner = Some(spinner);
            }
            Progress::ClassifyingZone(false) => finish(bars.spinner.take()),
            Progress::ComfortMap { zone, report } => map_lines(zone, report),
            Progress::ExtraUnsafe(report) => extra_unsafe_lines(report),
            Progress::OursSkipped => {
                println!("    ours policy: not trained (comfort.map = \"none\": no comfort value function)");
            }
            Progress::Training(plan) => {
                training_line(plan);
                let overall = self.multi.add(ProgressBar::new(plan.runs as u64));
                overall.set_style(style("{prefix:>16} {pos}/{len} runs done, {elapsed_precise}"));
                overall.set_prefix("training");
                bars.overall = Some(overall);
            }
            Progress::TrainingStep { run, id, step, validation_return, .. } => {
                let bar = bars.runs.entry(run).or_insert_with(|| self.run_bar(id));
                bar.set_position(step as u64);
                if let Some(v) = validation_return {
                    bar.set_message(format!("val return {v:.2}"));
                }
            }
            Progress::TrainingEnded(run) => {
                if let Some(bar) = bars.runs.remove(&run) {
                    bar.finish_and_clear();
                    self.multi.remove(&bar);
                }
                if let Some(overall) = &bars.overall {
                    overall.inc(1);
                    if overall.position() >= overall.length().unwrap_or(0) {
                        finish(bars.overall.take());
                    }
                }
            }
            Progress::Policy { dir, meta, last, fresh } => self.multi.suspend(|| policy_lines(dir, meta, last, fresh)),
            Progress::Curves(path) => println!("  training curves: {}", path.display()),
            Progress::Published { id, new } => {
                let what = if new { "published" } else { "already published" };
                println!(
                    "  artifact set {id}: {what} (GET /v1/artifact-sets; POST /v1/artifacts/reload switches to it)"
                );
            }
        }
    }

    fn run_bar(&self, id: PolicyId) -> ProgressBar {
        let bar = self.multi.add(ProgressBar::new(self.max_steps));
        bar.set_style(style(
            "{prefix:>16} [{bar:40.cyan/blue}] {pos}/{len} steps {per_sec} {msg} {elapsed_precise} (eta {eta})",
        ));
        bar.set_prefix(format!("{} seed {}", id.name.as_str(), id.seed));
        bar
    }
}

fn finish(bar: Option<ProgressBar>) {
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
}

fn solver_bar(name: ValueFunctionName) -> ProgressBar {
    let bar = ProgressBar::new(0);
    bar.set_style(style("{prefix:>9} [{bar:40.cyan/blue}] {pos}/{len} steps {msg} {elapsed_precise}"));
    bar.set_prefix(name.as_str());
    bar
}

fn started(problem: &ReachProblem) {
    let axes: Vec<String> = problem
        .model
        .axis_names()
        .iter()
        .zip(&problem.grid.axes)
        .map(|(name, a)| format!("{name} {}", a.nodes))
        .collect();
    let horizon = match problem.settings.stop {
        crate::reach::Stop::At(t) => format!("T = {t} s"),
        crate::reach::Stop::Converged { tolerance, cap, .. } => {
            format!("until it changes by less than {tolerance} m (at most {cap} s)")
        }
    };
    eprintln!(
        "precompute: game {}, grid {} = {} nodes, {horizon}, {:?} + {:?}, CFL {}",
        problem.model.game_name(),
        axes.join(" x "),
        problem.grid.len(),
        problem.settings.spatial,
        problem.settings.time,
        problem.settings.cfl
    );
}

fn value_line(dir: &Path, meta: &ValueFunctionMeta, fresh: bool) {
    let (npy, _) = artifact::value_paths(dir, meta.name);
    let horizon = match meta.converged {
        Some(true) => format!(
            "converged at {} s, last change {:.1e} m",
            meta.horizon,
            meta.convergence.last().map_or(0.0, |c| c.1)
        ),
        Some(false) => format!("NOT converged by the cap of {} s", meta.horizon),
        None => format!("T = {} s", meta.horizon),
    };
    println!(
        "{:>8}: {} ({}; {horizon}; {} steps of {:.4} s, solved in {:.2} s{}); unsafe volume {:.2} %{}",
        meta.name.as_str(),
        npy.display(),
        if fresh { "written" } else { "up to date" },
        meta.time_steps,
        meta.dt,
        meta.wall_time_s,
        if fresh { "" } else { " earlier" },
        100.0 * meta.unsafe_volume_fraction,
        if meta.startled_fraction > 0.0 {
            format!(", startled box on {:.2} % of nodes", 100.0 * meta.startled_fraction)
        } else {
            String::new()
        }
    );
}

/// The share of dangerous observed states (docs/model.md section 6: 5-10 % in real SPMD data).
fn observed_line(share: &DangerShare, events: usize) {
    println!(
        "observed states: {} in {events} events, {:.2} % dangerous (V_nominal <= 0; {:.2} % off the grid, valued by extrapolation)",
        share.states,
        100.0 * share.dangerous_fraction(),
        100.0 * share.off_grid_fraction()
    );
}

fn comfort_lines(dir: &Path, meta: &ComfortModelMeta, fresh: bool) {
    let r = &meta.report;
    let (onnx, _) = artifact::comfort_paths(dir);
    let restarts = meta.config["comfort"]["autoencoder"]["restarts"].as_u64().unwrap_or(1);
    println!(
        " comfort model: {} ({}; seed {} kept of {restarts} restarts, {} epochs, final loss {:.4}, trained in {:.1} s); threshold {:.4}",
        onnx.display(),
        if fresh { "trained" } else { "up to date" },
        r.chosen_seed,
        r.loss.train.len(),
        r.loss.train.last().copied().unwrap_or(f64::NAN),
        r.wall_time_s,
        meta.threshold
    );
    println!(
        "   training states: {} safe / {} dangerous ({:.1} % dangerous) observed; {} / {} ({:.1} %) with synthetic states",
        r.balance_observed.safe,
        r.balance_observed.dangerous,
        100.0 * r.balance_observed.dangerous_fraction(),
        r.balance_augmented.safe,
        r.balance_augmented.dangerous,
        100.0 * r.balance_augmented.dangerous_fraction()
    );
    let (rule, states) = r.threshold_rule;
    let name = |v: serde_json::Result<serde_json::Value>| {
        v.map(|v| v.as_str().unwrap_or_default().to_owned()).unwrap_or_default()
    };
    println!(
        "   threshold by {} on the {} validation states; on the test split ({} observed, {} synthetic states):",
        name(serde_json::to_value(rule)),
        name(serde_json::to_value(states)),
        r.test_observed.n,
        r.test_synthetic.n
    );
    for d in &r.detectors {
        for (what, m) in [("observed", &d.test_observed), ("synthetic", &d.test_synthetic)] {
            println!(
                "   {:<22} {what:<9} precision {:.3} recall {:.3} F1 {:.3} (best {:.3}) ROC AUC {:.3} ({} dangerous)",
                d.name, m.precision, m.recall, m.f1, m.best_f1, m.roc_auc, m.positives
            );
        }
    }
}

/// The comfort map's figures (docs/model.md section 3).
fn map_lines(zone: &Region, r: &ComfortMapReport) {
    println!(
        " comfort map: interaction zone {} = {:.2} % of the grid, {:.1} % of it within the training data's support",
        describe_region(zone),
        100.0 * r.zone_share_of_grid(),
        100.0 * r.supported_share_of_zone()
    );
    println!(
        "   startled box on {:.2} % of the grid's nodes ({:.1} % of the zone's, {} outside it) and on {:.2} % of the observed states ({} of {}; {} off the grid)",
        100.0 * r.startled_share_of_grid(),
        100.0 * r.startled_share_of_zone(),
        r.startled_outside_zone,
        100.0 * r.startled_share_of_observed(),
        r.observed_startled,
        r.observed_states,
        r.observed_off_grid
    );
}

/// `|dx| <= 10 m, |dy| <= 2.5 m` for a region.
fn describe_region(r: &Region) -> String {
    let parts: Vec<String> = REGION_AXES
        .into_iter()
        .zip(r.bounds)
        .zip(["m", "m/s", "m"])
        .filter_map(|((name, range), unit)| {
            range.map(|b| {
                if b.lo == -b.hi { format!("|{name}| <= {} {unit}", b.hi) } else { format!("{name} in {b} {unit}") }
            })
        })
        .collect();
    if parts.is_empty() { "everywhere".into() } else { parts.join(", ") }
}

/// Where the comfort-aware value function adds unsafe states (the paper's Figure 1 finding).
fn extra_unsafe_lines(r: &ExtraUnsafeReport) {
    println!(
        "extra unsafe region (comfort unsafe, nominal safe): {} nodes = {:.2} % of the grid, {:.1} % of them in the interaction zone",
        r.whole.nodes,
        100.0 * r.whole.fraction,
        100.0 * r.in_zone as f64 / r.whole.nodes.max(1) as f64
    );
    let describe = |e: &ExtraUnsafe| match (e.bounds, e.centroid) {
        (Some(b), Some(c)) => format!(
            "within dx [{:.2}, {:.2}] m, dv [{:.2}, {:.2}] m/s, dy [{:.2}, {:.2}] m (grid nodes); centroid ({:.1} m, {:.1} m/s, {:.2} m)",
            b[0].lo, b[0].hi, b[1].lo, b[1].hi, b[2].lo, b[2].hi, c[0], c[1], c[2]
        ),
        _ => "none".to_owned(),
    };
    println!("  {}", describe(&r.whole));
    for s in &r.slices {
        println!(
            "  on Figure 1's slice dy = {} m: unsafe nodes {} of {} nominal, {} comfort-aware; extra: {} nodes, {}",
            s.dy,
            s.nominal_unsafe,
            s.nodes,
            s.comfort_unsafe,
            s.extra.nodes,
            describe(&s.extra)
        );
    }
}

fn training_line(plan: &TrainingPlan) {
    eprintln!(
        "policies: {} training runs ({} seeds of {}) on {} training events (validation: {} events), budget {} steps each",
        plan.runs, plan.seeds, plan.policies, plan.train_events, plan.validation_events, plan.max_steps
    );
}

fn policy_lines(dir: &Path, meta: &PolicyMeta, last: Option<&CurvePoint>, fresh: bool) {
    let t = &meta.training;
    let [onnx, _, csv] = policy_artifact::policy_paths(dir, PolicyId { name: meta.name, seed: meta.seed });
    println!(
        "{:>8} seed {}: {} ({}; stopped by {:?} after {} steps / {} episodes / {} updates in {:.1} s = {:.0} env steps/s; \
         kept step {} with validation return {:.2}); curves {}",
        meta.name.as_str(),
        meta.seed,
        onnx.display(),
        if fresh { "trained" } else { "up to date" },
        t.stop_reason,
        t.env_steps,
        t.episodes,
        t.updates,
        t.wall_time_s,
        t.env_steps_per_s,
        t.best_step,
        t.best_validation_return,
        csv.display()
    );
    if let Some(c) = last {
        println!(
            "          last validation: return {:.2}, goal {:.0} %, collision {:.0} %, off road {:.0} %",
            c.validation_return,
            100.0 * c.goal_rate,
            100.0 * c.collision_rate,
            100.0 * c.off_road_rate
        );
    }
}
