//! Precompute: solve (or reuse) the value functions, the comfort model and the policies, in
//! that order, writing each as an artifact as soon as it is made.

use std::ops::ControlFlow;

use anyhow::{Context, Result, bail};

use super::progress::{ExtraUnsafeReport, Progress, Report, SliceReport, Stop, TrainingPlan};
use super::{comfort_model, policies};
use crate::app::jobs::JobSpec;
use crate::artifact::{self, ArtifactError, FieldOrigin, ValueFunctionMeta};
use crate::comfort::ComfortMapSource;
use crate::comfort::dataset::danger_share;
use crate::config::Config;
use crate::jobs::NamedConfiguration;
use crate::nav::{PolicyId, PolicyName};
use crate::plot::value_slice::FIGURE_DYS;
use crate::reach::compare::{extra_unsafe, extra_unsafe_where};
use crate::reach::{Game, ReachProblem, ValueFunction, ValueFunctionName};
use crate::store::events::StoredEvent;

/// What to precompute.
#[derive(Clone, Copy, Debug, Default)]
pub struct PrecomputeOptions {
    /// Recompute even artifacts that are up to date.
    pub force: bool,
    /// Stop after the value functions (and, for a learned map, the comfort model).
    pub values_only: bool,
    /// Stop after the nominal value function: what a server needs to start (the rest can
    /// follow as jobs behind it).
    pub nominal_only: bool,
}

/// How far [`ensure_values`] goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Upto {
    /// The nominal value function.
    Nominal,
    /// And the comfort model (for a learned map).
    ComfortModel,
    /// And the comfort value function.
    Comfort,
}

impl Upto {
    /// Up to the value function `name`.
    pub fn of(name: ValueFunctionName) -> Self {
        match name {
            ValueFunctionName::Nominal => Self::Nominal,
            ValueFunctionName::Comfort => Self::Comfort,
        }
    }

    /// Up to the value function the reward of `policy` uses.
    pub fn for_policy(policy: PolicyName) -> Self {
        Self::of(policy.value_function())
    }
}

/// The value functions made so far.
pub struct Values {
    /// `V_nominal`.
    pub nominal: ValueFunction,
    /// `V_comfort`, when configured and asked for.
    pub comfort: Option<ValueFunction>,
}

impl Values {
    /// The value function the reward of `policy` uses.
    pub fn for_policy(&self, policy: PolicyName) -> Result<&ValueFunction> {
        match policy {
            PolicyName::Fisac19 => Ok(&self.nominal),
            PolicyName::Ours => self.comfort.as_ref().ok_or_else(|| {
                anyhow::anyhow!("the ours policy needs the comfort value function, and comfort.map is \"none\"")
            }),
        }
    }
}

/// Runs the precompute of the context's configuration over its store's events, reporting
/// as it goes: the jobs a sweep of the configured policies and seeds would enqueue, run here
/// in-process by the same functions as their bodies (see `make`).
pub fn precompute(ctx: &super::Context, options: PrecomputeOptions, report: Report<'_>) -> Result<()> {
    let config = ctx.config();
    let splits = ctx.splits()?;
    let never = &|| false;
    // With a shared artifact store, the local folder is its cache: brought up to date
    // before, and what was made shared after (also when a later step fails).
    let storage = crate::artifact::storage::ArtifactStorage::open(config.artifacts.url.as_deref())?;
    let root = std::path::Path::new("");
    ctx.block_on(storage.pull(config.artifacts_dir(), root))?;
    let made = if options.nominal_only {
        ensure_values(config, &splits, Upto::Nominal, options.force, report, never).map(drop)
    } else {
        make(config, &splits, options, report, never)
    };
    ctx.block_on(storage.push(config.artifacts_dir(), root))?;
    made?;
    if !options.values_only && !options.nominal_only {
        // What a replica may now switch to without a restart.
        let store = ctx.block_on(ctx.store())?;
        let (set, new) = ctx.block_on(super::sets::publish(config, &storage, store, "precompute"))?;
        report(Progress::Published { id: &set.id, new });
    }
    Ok(())
}

/// The steps of [`precompute`] between the download and the upload: the plan a sweep of
/// this configuration's policies and seeds makes (`app::jobs::stages`), each job run here by
/// the functions its body runs in a worker: the value stage by [`ensure_values`], then every
/// `train-policy` by [`policies::ensure_policy`], one per core at a time.
fn make(
    config: &Config,
    splits: &[Vec<StoredEvent>; 3],
    options: PrecomputeOptions,
    report: Report<'_>,
    never: Stop<'_>,
) -> Result<()> {
    let mut names = vec![PolicyName::Fisac19];
    if config.comfort.map != ComfortMapSource::None {
        names.push(PolicyName::Ours);
    }
    let seeds: Vec<u64> = crate::nav::training_seeds(&config.dqn).collect();
    let [value_stage, training_stage] = super::jobs::stages(config, &names, &seeds, &[NamedConfiguration::default()]);
    let mut values = None;
    for spec in &value_stage {
        let JobSpec::SolveValue(crate::app::jobs::solve_value::SolveValue { function, .. }) = spec else {
            unreachable!("the value stage solves values")
        };
        values = Some(ensure_values(config, splits, Upto::of(*function), options.force, report, never)?);
    }
    let values = values.context("the plan has a value stage")?;
    if values.comfort.is_none() {
        report(Progress::OursSkipped);
    }
    if options.values_only {
        return Ok(());
    }
    let sets = policies::TrainingSets::new(config, splits)?;
    let mut runs = Vec::new();
    for spec in &training_stage {
        let JobSpec::TrainPolicy(crate::app::jobs::train_policy::TrainPolicy { policy, seed, .. }) = spec else {
            unreachable!("the training stage trains")
        };
        runs.push((PolicyId { name: *policy, seed: *seed }, values.for_policy(*policy)?));
    }
    let fresh = |id: PolicyId| {
        let sha = super::value_sha(config, id.name);
        !options.force && sha.is_ok_and(|sha| policies::up_to_date_policy(config, &sets, id, &sha).is_some())
    };
    let (kept, todo): (Vec<_>, Vec<_>) = runs.into_iter().partition(|(id, _)| fresh(*id));
    // The runs kept, in order (each says so), then the others, one per core at a time.
    for (slot, &(id, value)) in kept.iter().enumerate() {
        policies::ensure_policy(config, &sets, policies::RunToTrain { id, value, slot }, false, report, never)?;
    }
    if !todo.is_empty() {
        report(Progress::Training(&TrainingPlan {
            runs: todo.len(),
            seeds: seeds.len(),
            policies: names.iter().map(|n| n.as_str()).collect::<Vec<_>>().join(" and "),
            train_events: sets.train.len(),
            validation_events: sets.validation.len().min(config.dqn.validation_events),
            max_steps: config.dqn.max_steps,
        }));
    }
    // Each run is written as soon as it is trained: a failure later keeps it.
    let results = policies::on_cores(todo.len(), |slot| {
        let (id, value) = todo[slot];
        policies::ensure_policy(config, &sets, policies::RunToTrain { id, value, slot }, options.force, report, never)
    });
    let failures: Vec<String> = results.iter().filter_map(|r| r.as_ref().err()).map(|e| format!("{e:#}")).collect();
    let drawn = policies::draw_curves(config, report);
    if !failures.is_empty() {
        bail!(
            "{} of {} training runs failed (the others are written): {}",
            failures.len(),
            todo.len(),
            failures.join("; ")
        );
    }
    drawn
}

/// The value functions up to `upto` (and the comfort model a learned map needs): each
/// loaded when up to date, made and written otherwise.
pub fn ensure_values(
    config: &Config,
    splits: &[Vec<StoredEvent>; 3],
    upto: Upto,
    force: bool,
    report: Report<'_>,
    stop: Stop<'_>,
) -> Result<Values> {
    let problem = super::reach_problem(config);
    report(Progress::Started(&problem));
    let nominal_game = || Ok((problem.nominal_game(), FieldOrigin::default()));
    let nominal_name = ValueFunctionName::Nominal;
    let (nominal, _) = ensure_value(config, &problem, nominal_name, nominal_game, None, force, report, stop)?;
    let share = danger_share(splits.iter().flatten().map(|e| &e.event), &nominal);
    report(Progress::Observed { share: &share, events: splits.iter().map(Vec::len).sum() });
    if upto == Upto::Nominal {
        return Ok(Values { nominal, comfort: None });
    }
    let comfort = match config.comfort.map {
        ComfortMapSource::None => None,
        ComfortMapSource::Boxes if upto == Upto::ComfortModel => None,
        ComfortMapSource::Boxes => {
            let game = || {
                let field = super::configured_comfort_field(config, &problem).context("comfort boxes configured")?;
                Ok((problem.game(field), FieldOrigin::default()))
            };
            Some(ensure_value(config, &problem, ValueFunctionName::Comfort, game, None, force, report, stop)?.0)
        }
        ComfortMapSource::Learned => {
            let (model, meta) = comfort_model::ensure_comfort_model(config, &nominal, splits, force, report)?;
            if upto == Upto::ComfortModel {
                return Ok(Values { nominal, comfort: None });
            }
            let zone = config.comfort.zone;
            let game = || {
                report(Progress::ClassifyingZone(true));
                let field = model.comfort_field(
                    &problem.grid,
                    &problem.model,
                    problem.nominal,
                    problem.startled,
                    config.comfort.da_samples,
                    &zone,
                );
                report(Progress::ClassifyingZone(false));
                let field = field?;
                let map = comfort_model::measure_map(&problem.grid, &problem.model, &field, &zone, splits);
                let origin = FieldOrigin {
                    comfort_model_sha256: Some(meta.onnx_sha256.clone()),
                    comfort_map: Some(map),
                    ..FieldOrigin::default()
                };
                Ok((problem.game(field), origin))
            };
            let sha = Some(meta.onnx_sha256.as_str());
            let comfort_name = ValueFunctionName::Comfort;
            let (vf, vmeta) = ensure_value(config, &problem, comfort_name, game, sha, force, report, stop)?;
            if let Some(map) = &vmeta.comfort_map {
                report(Progress::ComfortMap { zone: &zone, report: map });
            }
            Some(vf)
        }
    };
    if let Some(comfort) = &comfort {
        report(Progress::ExtraUnsafe(&extra_unsafe_report(config, &problem, &nominal, comfort)));
    }
    Ok(Values { nominal, comfort })
}

/// Solves `game` and writes it as artifact `name`.
fn solve_and_write(
    config: &Config,
    problem: &ReachProblem,
    name: ValueFunctionName,
    game: &Game,
    mut origin: FieldOrigin,
    report: Report<'_>,
    stop: Stop<'_>,
) -> Result<(ValueFunction, ValueFunctionMeta)> {
    let solution = problem.solve(game, |p| {
        report(Progress::Solving { name, step: p.step, steps: p.steps, time: p.time, change: p.change });
        if stop() { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    });
    report(Progress::Solved(name));
    let solution = solution.with_context(|| format!("solving the {} value function", name.as_str()))?;
    origin.startled_fraction = game.cyclist().non_first_fraction();
    if solution.converged == Some(false) {
        tracing::warn!(
            "the {} value function did not converge by the cap of {} s (the last change was {:.4} m; \
             reachability.speed.horizon): its value is the finite-horizon one, recorded so in its sidecar",
            name.as_str(),
            solution.horizon,
            solution.changes.last().map_or(f64::NAN, |c| c.1)
        );
    }
    let dir = config.artifacts_dir();
    let meta =
        artifact::write_value_function(dir, name, config, &problem.grid, &problem.model, &solution, game, origin)?;
    Ok((problem.solved(&solution, game), meta))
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
#[allow(clippy::too_many_arguments)]
fn ensure_value(
    config: &Config,
    problem: &ReachProblem,
    name: ValueFunctionName,
    game: impl FnOnce() -> Result<(Game, FieldOrigin)>,
    comfort_model_sha256: Option<&str>,
    force: bool,
    report: Report<'_>,
    stop: Stop<'_>,
) -> Result<(ValueFunction, ValueFunctionMeta)> {
    let cached = if force { None } else { up_to_date(config, name)? }
        .filter(|(_, meta)| meta.comfort_model_sha256.as_deref() == comfort_model_sha256);
    let (vf, meta, fresh) = match cached {
        Some((vf, meta)) => (vf, meta, false),
        None => {
            let (game, origin) = game()?;
            let (vf, meta) = solve_and_write(config, problem, name, &game, origin, report, stop)?;
            (vf, meta, true)
        }
    };
    report(Progress::Value { dir: config.artifacts_dir(), meta: &meta, fresh });
    Ok((vf, meta))
}

/// Where the comfort-aware value function adds unsafe states: over the grid, in the
/// interaction zone, and on the slice of Figure 1.
fn extra_unsafe_report(
    config: &Config,
    problem: &ReachProblem,
    nominal: &ValueFunction,
    comfort: &ValueFunction,
) -> ExtraUnsafeReport {
    let zone = config.comfort.zone;
    let in_zone = extra_unsafe_where(nominal, comfort, |s| zone.contains(s)).nodes;
    // The node layer nearest each of the figure's lateral ranges.
    let axis = problem.grid.axes[2];
    let slices = FIGURE_DYS
        .iter()
        .map(|&dy| {
            let k = (((dy - axis.min) / axis.spacing()).round().max(0.0) as usize).min(axis.nodes - 1);
            let dy = axis.coordinate(k);
            let layer = |v: &ValueFunction| v.values().index_axis(ndarray::Axis(2), k).to_owned();
            let unsafe_nodes = |v: &ValueFunction| layer(v).iter().filter(|&&x| x <= 0.0).count();
            SliceReport {
                dy,
                nodes: layer(nominal).len(),
                nominal_unsafe: unsafe_nodes(nominal),
                comfort_unsafe: unsafe_nodes(comfort),
                extra: extra_unsafe_where(nominal, comfort, |s| (s[2] - dy).abs() < 0.5 * axis.spacing()),
            }
        })
        .collect();
    ExtraUnsafeReport { whole: extra_unsafe(nominal, comfort), in_zone, slices }
}
