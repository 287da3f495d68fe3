//! `cyclesafe precompute`: solve and write the value functions.

use std::ops::ControlFlow;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use super::{comfort_step, policy_step};
use crate::artifact::{self, ArtifactError, ValueFunctionMeta};
use crate::config::{ComfortMapSource, Config, ValueFunctionName};
use crate::nav::PolicyName;
use crate::reach::compare::extra_unsafe;
use crate::reach::{CyclistVehicleGame, ReachProblem, ValueFunction};

/// Options of `cyclesafe precompute`.
#[derive(Debug, Args)]
pub struct PrecomputeArgs {
    /// Recompute even artifacts that are up to date.
    #[arg(long)]
    pub force: bool,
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
    comfort_model_sha256: Option<&str>,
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
    let startled = game.cyclist.non_first_fraction();
    let meta = artifact::write_value_function(
        config.artifacts_dir(),
        name,
        config,
        &problem.grid,
        &solution,
        startled,
        comfort_model_sha256,
    )?;
    Ok((ValueFunction::new(problem.grid, solution.values), meta))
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
/// made from the same comfort model), solved and written otherwise.
fn ensure_value(
    config: &Config,
    problem: &ReachProblem,
    name: ValueFunctionName,
    game: impl FnOnce() -> Result<CyclistVehicleGame>,
    comfort_model_sha256: Option<&str>,
    force: bool,
) -> Result<ValueFunction> {
    let cached = if force { None } else { up_to_date(config, name)? }
        .filter(|(_, meta)| meta.comfort_model_sha256.as_deref() == comfort_model_sha256);
    let (vf, meta, fresh) = match cached {
        Some((vf, meta)) => (vf, meta, false),
        None => {
            let (vf, meta) = solve_and_write(config, problem, name, &game()?, comfort_model_sha256)?;
            (vf, meta, true)
        }
    };
    print_summary(config.artifacts_dir(), &meta, fresh);
    Ok(vf)
}

/// Runs `cyclesafe precompute`.
pub fn run(config: &Config, args: &PrecomputeArgs) -> Result<()> {
    let started = Instant::now();
    let problem = ReachProblem::from_config(config);
    let [n0, n1, n2] = problem.grid.shape();
    eprintln!(
        "precompute: grid {n0} x {n1} x {n2} = {} nodes, T = {} s, {:?} + {:?}, CFL {}",
        problem.grid.len(),
        problem.horizon,
        problem.settings.spatial,
        problem.settings.time,
        problem.settings.cfl
    );
    let nominal =
        ensure_value(config, &problem, ValueFunctionName::Nominal, || Ok(problem.nominal_game()), None, args.force)?;
    let comfort = match config.comfort.map {
        ComfortMapSource::None => None,
        ComfortMapSource::Boxes => {
            let game = || {
                let field = problem.configured_comfort_field(config).context("comfort boxes configured")?;
                Ok(problem.game(field))
            };
            Some(ensure_value(config, &problem, ValueFunctionName::Comfort, game, None, args.force)?)
        }
        ComfortMapSource::Learned => {
            let (model, meta) = comfort_step::ensure_comfort_model(config, &nominal, args.force)?;
            let game = || {
                let spinner = ProgressBar::new_spinner();
                spinner.set_message("comfort map: classifying the grid through ONNX Runtime");
                spinner.enable_steady_tick(std::time::Duration::from_millis(200));
                let field =
                    model.comfort_field(&problem.grid, problem.nominal, problem.startled, config.comfort.da_samples)?;
                spinner.finish_and_clear();
                Ok(problem.game(field))
            };
            Some(ensure_value(config, &problem, ValueFunctionName::Comfort, game, Some(&meta.onnx_sha256), args.force)?)
        }
    };
    if let Some(comfort) = &comfort {
        let extra = extra_unsafe(&nominal, comfort);
        println!(
            "extra unsafe region (comfort unsafe, nominal safe): {} nodes = {:.2} % of the grid",
            extra.nodes,
            100.0 * extra.fraction
        );
        if let (Some(b), Some(c)) = (extra.bounds, extra.centroid) {
            println!(
                "  within dx [{:.1}, {:.1}] m, dv [{:.1}, {:.1}] m/s, dy [{:.1}, {:.1}] m; centroid ({:.1} m, {:.1} m/s, {:.1} m)",
                b[0].lo, b[0].hi, b[1].lo, b[1].hi, b[2].lo, b[2].hi, c[0], c[1], c[2]
            );
        }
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
