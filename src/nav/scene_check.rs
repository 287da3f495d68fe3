//! The safety filter's promise in scenes, measured (docs/model.md section 5a): from scenes of
//! two to four cyclists with every `V(s_i)` above the filter's margin, the filtered AV (a
//! random or a learned policy underneath, acting on the critical cyclist) driven in the
//! simulator's own step against every cyclist at once; how many runs reach
//! `min_i V(s_i) <= 0`, how many collide, and how many of those had a conflict flagged
//! before. A pairwise decomposition cannot certify every scene: this counts how often it
//! fails instead of hiding it.
//!
//! **The starts** (the game with speed; the vehicle's speed and the first cyclist's state
//! drawn uniformly over the grid, as the single-cyclist check draws them): `in-line`, a
//! second cyclist 3 to 8 m ahead of the first, within 0.2 m across, at its speed; `abreast`,
//! a second within 0.5 m along the road and 0.8 to 1.3 m to the first one's left, at its
//! speed; `both-sides`, one cyclist 0.5 to 2.5 m to the vehicle's right and one 0.5 to 2.5 m
//! to its left, the second -5 to 10 m along the road from the first, each at its own speed;
//! `anywhere`, two to four cyclists each drawn over the grid. A start is kept when every
//! cyclist's `V` exceeds the margin.
//!
//! **The adversaries.** `worst-case`: each cyclist plays its own pairwise worst case
//! `d*(s_i)`, uncoordinated. `best-reply`: each cyclist takes the corner of its box that
//! makes its value one step ahead smallest against the action taken; for the scene's value
//! (the smallest over cyclists) one step ahead this is also the coordinated search over the
//! cyclists' joint choices, as the minimum over joint corners of `min_i V_i` is the
//! minimum over `i` of each cyclist's own best reply. A coordinated search over more than
//! one step is not made.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::env::{AvState, CyclistState, NavSettings, RawObservation, encounter};
use super::filter::SafetyFilter;
use super::invariance::{Adversary, CheckSettings, Underneath, reply};
use crate::reach::{Model, ValueFunction};

/// Where scene runs start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SceneStart {
    /// Two cyclists riding in line.
    InLine,
    /// Two cyclists side by side.
    Abreast,
    /// One cyclist on each side of the vehicle.
    BothSides,
    /// Two to four cyclists anywhere on the grid.
    Anywhere,
}

impl SceneStart {
    /// Every kind of start.
    pub const ALL: [SceneStart; 4] = [Self::InLine, Self::Abreast, Self::BothSides, Self::Anywhere];

    /// Its name in tables.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::InLine => "in-line",
            Self::Abreast => "abreast",
            Self::BothSides => "both-sides",
            Self::Anywhere => "anywhere",
        }
    }
}

/// One scene run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SceneRun {
    /// Cyclists in the scene.
    pub cyclists: usize,
    /// The smallest `min_i V(s_i)` over the run [m].
    pub min_value: f64,
    /// The step at which `min_i V(s_i) <= 0` was first reached.
    pub first_unsafe: Option<usize>,
    /// Whether a cyclist and the vehicle collided.
    pub collided: bool,
    /// Whether a conflict was flagged at the start.
    pub conflict_at_start: bool,
    /// Whether a conflict was flagged at any step up to the first unsafe one (or the end).
    pub conflict_flagged: bool,
    /// Whether a cyclist's state left the grid.
    pub left_grid: bool,
    /// Steps at which the filter replaced the policy's action.
    pub interventions: usize,
}

/// What a set of scene runs shows.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SceneSummary {
    /// Runs.
    pub runs: usize,
    /// Runs that reached `min_i V(s_i) <= 0`.
    pub unsafe_runs: usize,
    /// Runs that collided.
    pub collisions: usize,
    /// Of the runs that reached `V <= 0` or collided, how many had a conflict flagged before.
    pub failed_with_flag: usize,
    /// Runs with a conflict flagged at some step before any failure.
    pub flagged_runs: usize,
    /// Runs whose start was flagged.
    pub flagged_at_start: usize,
    /// Runs with a cyclist's state off the grid (counted apart: the value is extrapolated).
    pub left_grid: usize,
    /// Mean interventions per run.
    pub interventions_per_run: f64,
    /// The smallest value over every run [m].
    pub min_value: f64,
}

impl SceneSummary {
    /// The summary of `runs`.
    pub fn of(runs: &[SceneRun]) -> Self {
        let count = |f: &dyn Fn(&SceneRun) -> bool| runs.iter().filter(|r| f(r)).count();
        Self {
            runs: runs.len(),
            unsafe_runs: count(&|r| r.first_unsafe.is_some()),
            collisions: count(&|r| r.collided),
            failed_with_flag: count(&|r| (r.first_unsafe.is_some() || r.collided) && r.conflict_flagged),
            flagged_runs: count(&|r| r.conflict_flagged),
            flagged_at_start: count(&|r| r.conflict_at_start),
            left_grid: count(&|r| r.left_grid),
            interventions_per_run: runs.iter().map(|r| r.interventions as f64).sum::<f64>() / runs.len().max(1) as f64,
            min_value: runs.iter().map(|r| r.min_value).fold(f64::INFINITY, f64::min),
        }
    }
}

/// How scene starts are drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneSampling {
    /// Runs.
    pub runs: usize,
    /// Every cyclist's `V` must exceed this at the start [m].
    pub margin: f64,
    /// The kind of start.
    pub starts: SceneStart,
    /// Seed.
    pub seed: u64,
}

/// A cyclist of a drawn scene `(x, y, speed)` with the AV at the origin.
type Cyclist = [f64; 3];

/// A point of the grid: (dx, v_c, dy, v).
fn grid_point(value: &ValueFunction, rng: &mut ChaCha8Rng) -> [f64; 4] {
    let axes = &value.grid().axes;
    std::array::from_fn(|d| rng.random_range(axes[d].min..=axes[d].max))
}

/// A scene of kind `starts`: the AV's speed and the cyclists.
fn draw_scene(value: &ValueFunction, starts: SceneStart, rng: &mut ChaCha8Rng) -> (f64, Vec<Cyclist>) {
    let [dx, vc, dy, v] = grid_point(value, rng);
    let first = [dx, dy, vc];
    let cyclists = match starts {
        SceneStart::InLine => vec![first, [dx + rng.random_range(3.0..8.0), dy + rng.random_range(-0.2..0.2), vc]],
        SceneStart::Abreast => vec![first, [dx + rng.random_range(-0.5..0.5), dy + rng.random_range(0.8..1.3), vc]],
        SceneStart::BothSides => {
            let other = grid_point(value, rng);
            vec![
                [dx, -rng.random_range(0.5..2.5), vc],
                [dx + rng.random_range(-5.0..10.0), rng.random_range(0.5..2.5), other[1]],
            ]
        }
        SceneStart::Anywhere => {
            let k = rng.random_range(2..=4);
            (0..k)
                .map(|i| {
                    if i == 0 {
                        first
                    } else {
                        let p = grid_point(value, rng);
                        [p[0], p[2], p[1]]
                    }
                })
                .collect()
        }
    };
    (v, cyclists)
}

/// The observation of cyclist `c` from the AV on the open road.
fn observation(av: &AvState, c: Cyclist) -> RawObservation {
    let e = encounter(av, c);
    RawObservation {
        dx: e.dx,
        dv: e.dv,
        dy: e.dy,
        speed: av.v,
        lane_left: 1e6,
        lane_right: 1e6,
        goal_distance: 1e9,
        yaw: av.yaw,
    }
}

/// One run of the scene `(speed, cyclists)`.
fn drive(
    filter: &SafetyFilter<'_>,
    nav: &NavSettings,
    underneath: Underneath<'_>,
    settings: CheckSettings,
    (speed, start): (f64, &[Cyclist]),
    adversary: Adversary,
    rng: &mut ChaCha8Rng,
) -> anyhow::Result<SceneRun> {
    let value = filter.value();
    let mut av = AvState { x: 0.0, y: 0.0, v: speed, yaw: 0.0 };
    let mut cyclists: Vec<CyclistState> = start.iter().map(|&[x, y, v]| CyclistState { x, y, v }).collect();
    let mut run = SceneRun {
        cyclists: start.len(),
        min_value: f64::INFINITY,
        first_unsafe: None,
        collided: false,
        conflict_at_start: false,
        conflict_flagged: false,
        left_grid: false,
        interventions: 0,
    };
    let observe = |run: &mut SceneRun, av: &AvState, cyclists: &[CyclistState], step: usize| {
        for c in cyclists {
            let e = encounter(av, [c.x, c.y, c.v]);
            let v = value.at(&e);
            run.left_grid |= !v.is_ok_and(|v| v.inside());
            let v = v.map_or(f64::NEG_INFINITY, |v| v.value);
            run.min_value = run.min_value.min(v);
            if v <= 0.0 && run.first_unsafe.is_none() {
                run.first_unsafe = Some(step);
            }
            run.collided |= e.dx.hypot(e.dy) <= nav.collision_radius;
        }
    };
    observe(&mut run, &av, &cyclists, 0);
    for step in 0..settings.steps {
        if run.collided {
            break;
        }
        let scene: Vec<RawObservation> = cyclists.iter().map(|c| observation(&av, [c.x, c.y, c.v])).collect();
        let now: Vec<f64> =
            scene.iter().map(|o| value.at(&o.encounter()).map_or(f64::NEG_INFINITY, |v| v.value)).collect();
        let critical = super::filter::critical(&now);
        let chosen = underneath.choose(&scene[critical], nav, rng)?;
        let decided = filter.decide_scene(&scene, chosen, &nav.actions);
        if step == 0 {
            run.conflict_at_start = decided.conflict;
        }
        if run.first_unsafe.is_none() {
            run.conflict_flagged |= decided.conflict;
        }
        run.interventions += usize::from(decided.decision.replaced);
        let action = decided.decision.action;
        let inputs: Vec<[f64; 2]> = scene.iter().map(|o| reply(filter, o, &o.encounter(), action, adversary)).collect();
        av = av.advanced(action, nav.dt, nav.max_speed);
        for (c, d) in cyclists.iter_mut().zip(inputs) {
            *c = c.advanced(d, nav.dt, nav.cyclist_max_speed);
        }
        observe(&mut run, &av, &cyclists, step + 1);
    }
    Ok(run)
}

/// Runs from scenes drawn as `sampling` says against every cyclist playing `adversary` at
/// once; an error for a value function of the paper's game (its grid has no speed axes to
/// draw scenes over).
pub fn scene_runs(
    filter: &SafetyFilter<'_>,
    nav: &NavSettings,
    underneath: Underneath<'_>,
    settings: CheckSettings,
    sampling: SceneSampling,
    adversary: Adversary,
) -> anyhow::Result<Vec<SceneRun>> {
    let value = filter.value();
    anyhow::ensure!(
        matches!(value.model(), Model::Speed { .. }),
        "the scene check needs a value function of the game with speed"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(sampling.seed);
    let mut starts = Vec::with_capacity(sampling.runs);
    let mut attempts = 0usize;
    while starts.len() < sampling.runs {
        attempts += 1;
        anyhow::ensure!(
            attempts <= 10_000 * sampling.runs.max(1),
            "too few `{}` scenes with every V > {} to sample from",
            sampling.starts.as_str(),
            sampling.margin
        );
        let (speed, cyclists) = draw_scene(value, sampling.starts, &mut rng);
        let av = AvState { x: 0.0, y: 0.0, v: speed, yaw: 0.0 };
        let above = cyclists.iter().all(|&c| {
            let e = encounter(&av, c);
            c[2] >= 0.0 && value.at(&e).is_ok_and(|v| v.value > sampling.margin)
        });
        if above {
            starts.push((speed, cyclists));
        }
    }
    use rayon::prelude::*;
    starts
        .par_iter()
        .enumerate()
        .map(|(k, (speed, cyclists))| {
            let mut rng = ChaCha8Rng::seed_from_u64(underneath.seed(k));
            drive(filter, nav, underneath, settings, (*speed, cyclists), adversary, &mut rng)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::FilterSettings;
    use crate::nav::invariance::single_run;

    #[test]
    fn a_scene_of_one_runs_as_the_one_cyclist_check_and_a_twin_changes_nothing() {
        let (vf, nav) = crate::nav::filter::tests::quick_nominal();
        let config = crate::config::Config::quick();
        let filter = SafetyFilter::new(&vf, crate::app::recommend::filter_settings(&config, &nav)).unwrap();
        let settings = CheckSettings { steps: 40, max_yaw: config.dynamics.vehicle.max_yaw, dt: nav.dt };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut compared = 0;
        while compared < 12 {
            let (speed, cyclists) = draw_scene(&vf, SceneStart::Anywhere, &mut rng);
            let c = cyclists[0];
            let av = AvState { x: 0.0, y: 0.0, v: speed, yaw: 0.0 };
            let e = encounter(&av, c);
            if vf.at(&e).map_or(true, |v| v.value <= filter.settings().margin) {
                continue;
            }
            compared += 1;
            for adversary in [Adversary::WorstCase, Adversary::BestReply] {
                let random = Underneath::Random { seed: 9 };
                let single = single_run(&filter, &nav, (random, 9), settings, (e, c[2]), adversary).unwrap();
                let mut rng = ChaCha8Rng::seed_from_u64(9);
                let one = drive(&filter, &nav, random, settings, (speed, &[c]), adversary, &mut rng).unwrap();
                // The same states: the same smallest value, first unsafe step and collision.
                assert_eq!(one.min_value, single.min_value, "{adversary:?} from {e:?}");
                assert_eq!((one.first_unsafe, one.collided), (single.first_unsafe, single.collided));
                let mut rng = ChaCha8Rng::seed_from_u64(9);
                let twins = drive(&filter, &nav, random, settings, (speed, &[c, c]), adversary, &mut rng).unwrap();
                assert_eq!(
                    (twins.min_value, twins.first_unsafe, twins.collided),
                    (one.min_value, one.first_unsafe, one.collided)
                );
            }
        }
        // With the filter off (a margin no prediction falls below), two cyclists abreast
        // against their worst cases make some runs unsafe: the check can fail.
        let off = SafetyFilter::new(&vf, FilterSettings { margin: f64::NEG_INFINITY, ..*filter.settings() }).unwrap();
        let sampling = SceneSampling { runs: 60, margin: 0.5, starts: SceneStart::Abreast, seed: 2 };
        let runs =
            scene_runs(&off, &nav, Underneath::Random { seed: 1 }, settings, sampling, Adversary::WorstCase).unwrap();
        let summary = SceneSummary::of(&runs);
        assert_eq!(summary.runs, 60);
        assert!(summary.unsafe_runs > 0, "{summary:?}");
        assert!(runs.iter().all(|r| r.cyclists == 2));
    }
}
