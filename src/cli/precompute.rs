//! `cyclesafe precompute`: solve and write the value functions.

use std::ops::ControlFlow;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use super::{comfort_step, policy_step};
use crate::artifact::{self, ArtifactError, FieldOrigin, ValueFunctionMeta};
use crate::comfort::ComfortMapReport;
use crate::comfort::dataset::danger_share;
use crate::config::{ComfortMapSource, Config};
use crate::nav::PolicyName;
use crate::plot::value_slice::FIGURE_DY;
use crate::reach::ValueFunctionName;
use crate::reach::compare::{ExtraUnsafe, extra_unsafe, extra_unsafe_where};
use crate::reach::{CyclistVehicleGame, ReachProblem, ValueFunction};
use crate::store::events::StoredEvent;

/// Options of `cyclesafe precompute`.
#[derive(Debug, Args)]
pub struct PrecomputeArgs {
    /// Recompute even artifacts that are up to date.
    #[arg(long)]
    pub force: bool,
    /// Stop after the value functions (and, for a learned map, the comfort model): no policies.
    #[arg(long)]
    pub values_only: bool,
}

/// A progress bar over solver steps (drawn only on a terminal).
pub(crate) fn step_bar(label: &str) -> ProgressBar {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix:>9} [{bar:40.cyan/blue}] {pos}/{len} steps  {elapsed_precise} (eta {eta})",
        )
        .expect("the progress template is valid")
        .progress_chars("=> "),
    );
    bar.set_prefix(label.to_owned());
    bar
}

/// Solves `game` with a progress bar and writes it as artifact `name`.
fn solve_and_write(
    config: &Config,
    problem: &ReachProblem,
    name: ValueFunctionName,
    game: &CyclistVehicleGame,
    mut origin: FieldOrigin,
) -> Result<(ValueFunction, ValueFunctionMeta)> {
    let bar = step_bar(name.as_str());
    let solution = problem
        .solve(game, |p| {
            bar.set_length(p.steps as u64);
            bar.set_position(p.step as u64);
            ControlFlow::Continue(())
        })
        .with_context(|| format!("solving the {} value function", name.as_str()))?;
    bar.finish_and_clear();
    origin.startled_fraction = game.cyclist.non_first_fraction();
    let meta = artifact::write_value_function(config.artifacts_dir(), name, config, &problem.grid, &solution, origin)?;
    Ok((problem.value_function(solution.values), meta))
}

/// Loads artifact `name` if it is present, intact and made with this configuration.
fn up_to_date(config: &Config, name: ValueFunctionName) -> Result<Option<(ValueFunction, ValueFunctionMeta)>> {
    match artifact::load_value_function(config.artifacts_dir(), name, config) {
        Ok(found) => Ok(Some(found)),
        Err(ArtifactError::Missing { .. } | ArtifactError::ConfigMismatch { .. }) => Ok(None),
        Err(e @ (ArtifactError::HashMismatch { .. } | ArtifactError::Invalid { .. })) => {
            tracing::warn!("{e}; recomputing");
            Ok(None)
        }
        Err(e) => Err(e.into()),
    }
}

/// The value function `name` of `game`: loaded when up to date (and, for a learned map,
/// made from the same comfort model), solved and written otherwise. `game` gives the game
/// and where its disturbance field came from.
fn ensure_value(
    config: &Config,
    problem: &ReachProblem,
    name: ValueFunctionName,
    game: impl FnOnce() -> Result<(CyclistVehicleGame, FieldOrigin)>,
    comfort_model_sha256: Option<&str>,
    force: bool,
) -> Result<(ValueFunction, ValueFunctionMeta)> {
    let cached = if force { None } else { up_to_date(config, name)? }
        .filter(|(_, meta)| meta.comfort_model_sha256.as_deref() == comfort_model_sha256);
    let (vf, meta, fresh) = match cached {
        Some((vf, meta)) => (vf, meta, false),
        None => {
            let (game, origin) = game()?;
            let (vf, meta) = solve_and_write(config, problem, name, &game, origin)?;
            (vf, meta, true)
        }
    };
    print_summary(config.artifacts_dir(), &meta, fresh);
    Ok((vf, meta))
}

/// Runs `cyclesafe precompute`.
pub fn run(config: &Config, args: &PrecomputeArgs) -> Result<()> {
    let started = Instant::now();
    let problem = crate::app::reach_problem(config);
    let [n0, n1, n2] = problem.grid.shape();
    eprintln!(
        "precompute: grid {n0} x {n1} x {n2} = {} nodes, T = {} s, {:?} + {:?}, CFL {}",
        problem.grid.len(),
        problem.horizon,
        problem.settings.spatial,
        problem.settings.time,
        problem.settings.cfl
    );
    let nominal_game = || Ok((problem.nominal_game(), FieldOrigin::default()));
    let (nominal, _) = ensure_value(config, &problem, ValueFunctionName::Nominal, nominal_game, None, args.force)?;
    let splits = crate::app::load_splits(config)?;
    print_danger_share(&splits, &nominal);
    let comfort = match config.comfort.map {
        ComfortMapSource::None => None,
        ComfortMapSource::Boxes => {
            let game = || {
                let field =
                    crate::app::configured_comfort_field(config, &problem).context("comfort boxes configured")?;
                Ok((problem.game(field), FieldOrigin::default()))
            };
            Some(ensure_value(config, &problem, ValueFunctionName::Comfort, game, None, args.force)?.0)
        }
        ComfortMapSource::Learned => {
            let (model, meta) = comfort_step::ensure_comfort_model(config, &nominal, &splits, args.force)?;
            let game = || {
                let spinner = ProgressBar::new_spinner();
                spinner.set_message("comfort map: classifying the interaction zone through ONNX Runtime");
                spinner.enable_steady_tick(std::time::Duration::from_millis(200));
                let zone = config.comfort.zone;
                let field = model.comfort_field(
                    &problem.grid,
                    problem.nominal,
                    problem.startled,
                    config.comfort.da_samples,
                    &zone,
                )?;
                spinner.finish_and_clear();
                let report = comfort_step::measure_map(&problem.grid, &field, &zone, &splits);
                let origin = FieldOrigin {
                    comfort_model_sha256: Some(meta.onnx_sha256.clone()),
                    comfort_map: Some(report),
                    ..FieldOrigin::default()
                };
                Ok((problem.game(field), origin))
            };
            let (vf, vmeta) =
                ensure_value(config, &problem, ValueFunctionName::Comfort, game, Some(&meta.onnx_sha256), args.force)?;
            if let Some(report) = &vmeta.comfort_map {
                print_map(config, report);
            }
            Some(vf)
        }
    };
    if let Some(comfort) = &comfort {
        print_extra_unsafe(config, &problem, &nominal, comfort);
    }
    if args.values_only {
        println!("precompute (value functions only) finished in {:.1} s", started.elapsed().as_secs_f64());
        return Ok(());
    }
    let mut values = vec![(PolicyName::Fisac19, &nominal)];
    if let Some(comfort) = &comfort {
        values.push((PolicyName::Ours, comfort));
    } else {
        println!("    ours policy: not trained (comfort.map = \"none\": no comfort value function)");
    }
    policy_step::ensure_policies(config, &values, args.force)?;
    println!("precompute finished in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}

/// Where the comfort-aware value function adds unsafe states (the paper's Figure 1 finding):
/// over the grid, and on the slice of Figure 1.
fn print_extra_unsafe(config: &Config, problem: &ReachProblem, nominal: &ValueFunction, comfort: &ValueFunction) {
    let extra = extra_unsafe(nominal, comfort);
    let zone = config.comfort.zone;
    let in_zone = extra_unsafe_where(nominal, comfort, |s| zone.contains(s));
    println!(
        "extra unsafe region (comfort unsafe, nominal safe): {} nodes = {:.2} % of the grid, {:.1} % of them in the interaction zone",
        extra.nodes,
        100.0 * extra.fraction,
        100.0 * in_zone.nodes as f64 / extra.nodes.max(1) as f64
    );
    let describe = |e: &ExtraUnsafe| match (e.bounds, e.centroid) {
        (Some(b), Some(c)) => format!(
            "within dx [{:.1}, {:.1}] m, dv [{:.1}, {:.1}] m/s, dy [{:.1}, {:.1}] m; centroid ({:.1} m, {:.1} m/s, {:.1} m)",
            b[0].lo, b[0].hi, b[1].lo, b[1].hi, b[2].lo, b[2].hi, c[0], c[1], c[2]
        ),
        _ => "none".to_owned(),
    };
    println!("  {}", describe(&extra));
    // The node layer nearest the figure's lateral range.
    let axis = problem.grid.axes[2];
    let k = (((FIGURE_DY - axis.min) / axis.spacing()).round().max(0.0) as usize).min(axis.nodes - 1);
    let dy = axis.coordinate(k);
    let slice = extra_unsafe_where(nominal, comfort, |s| (s[2] - dy).abs() < 0.5 * axis.spacing());
    println!("  on Figure 1's slice dy = {dy} m: {} nodes, {}", slice.nodes, describe(&slice));
}

/// The share of dangerous observed states (MODEL.md 5: 5-10 % in real SPMD data).
fn print_danger_share(splits: &[Vec<StoredEvent>; 3], nominal: &ValueFunction) {
    let share = danger_share(splits.iter().flatten().map(|e| &e.event), nominal);
    println!(
        "observed states: {} in {} events, {:.2} % dangerous (V_nominal <= 0; {:.2} % off the grid, valued by extrapolation)",
        share.states,
        splits.iter().map(Vec::len).sum::<usize>(),
        100.0 * share.dangerous_fraction(),
        100.0 * share.off_grid_fraction()
    );
}

/// The comfort map's figures (MODEL.md 3.5).
fn print_map(config: &Config, r: &ComfortMapReport) {
    println!(
        " comfort map: interaction zone {} = {:.2} % of the grid, {:.1} % of it within the training data's support",
        describe_region(&config.comfort.zone),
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
fn describe_region(r: &crate::reach::sets::Region) -> String {
    let parts: Vec<String> = crate::reach::sets::REGION_AXES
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

fn print_summary(dir: &Path, meta: &ValueFunctionMeta, fresh: bool) {
    let (npy, _) = artifact::value_paths(dir, meta.name);
    println!(
        "{:>8}: {} ({}; {} steps of {:.4} s, solved in {:.2} s{}); unsafe volume {:.2} %{}",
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
