//! What the long use cases (precompute, policy training) report while they run. The use
//! cases only emit these; the command line draws them as progress bars and summary lines.

use std::path::Path;

use crate::artifact::policy_artifact::PolicyMeta;
use crate::artifact::{ComfortModelMeta, ValueFunctionMeta};
use crate::comfort::ComfortMapReport;
use crate::comfort::dataset::DangerShare;
use crate::nav::PolicyId;
use crate::nav::dqn::CurvePoint;
use crate::reach::compare::ExtraUnsafe;
use crate::reach::sets::Region;
use crate::reach::{ReachProblem, ValueFunctionName};

/// Where the comfort-aware value function adds unsafe states (the paper's Figure 1 finding).
#[derive(Clone, Debug)]
pub struct ExtraUnsafeReport {
    /// Over the whole grid.
    pub whole: ExtraUnsafe,
    /// How many of those nodes lie in the interaction zone.
    pub in_zone: usize,
    /// Figure 1's slices (the node layer nearest each of its lateral ranges).
    pub slices: Vec<SliceReport>,
}

/// What one slice of Figure 1 shows.
#[derive(Clone, Debug)]
pub struct SliceReport {
    /// The lateral range of the node layer [m].
    pub dy: f64,
    /// Its nodes.
    pub nodes: usize,
    /// Its nodes unsafe under the nominal value function.
    pub nominal_unsafe: usize,
    /// Its nodes unsafe under the comfort-aware one.
    pub comfort_unsafe: usize,
    /// The extra unsafe region on it.
    pub extra: ExtraUnsafe,
}

/// A plan of policy training runs.
#[derive(Clone, Debug)]
pub struct TrainingPlan {
    /// Runs to train.
    pub runs: usize,
    /// Seeds per policy.
    pub seeds: usize,
    /// The policies, as `fisac19 and ours`.
    pub policies: String,
    /// Training events.
    pub train_events: usize,
    /// Validation events used.
    pub validation_events: usize,
    /// Environment-step budget of each run.
    pub max_steps: usize,
}

/// One thing a running use case has to say.
#[derive(Clone, Copy, Debug)]
pub enum Progress<'a> {
    /// The artifacts were published as set `id` (`new`: not published before).
    Published {
        /// The set's id.
        id: &'a str,
        /// Whether it was published now for the first time.
        new: bool,
    },
    /// The precompute starts on this problem.
    Started(&'a ReachProblem),
    /// A solver step of value function `name` is done.
    Solving {
        /// Which value function.
        name: ValueFunctionName,
        /// Steps done.
        step: usize,
        /// Steps to the longest horizon (a converging solve may stop earlier).
        steps: usize,
        /// The horizon reached [s].
        time: f64,
        /// The last convergence check's largest change [m], once there is one.
        change: Option<f64>,
    },
    /// The solve of `name` ended (well or not).
    Solved(ValueFunctionName),
    /// A value function is ready in `dir`: `fresh` when written now, else up to date.
    Value {
        /// The artifact folder.
        dir: &'a Path,
        /// Its metadata.
        meta: &'a ValueFunctionMeta,
        /// Written now.
        fresh: bool,
    },
    /// The observed states of `events` events, valued by `V_nominal`.
    Observed {
        /// The share of dangerous and off-grid states.
        share: &'a DangerShare,
        /// Events in all splits.
        events: usize,
    },
    /// An epoch of the comfort model's training is done.
    ComfortEpoch {
        /// Epochs done (over all restarts).
        epoch: usize,
        /// Epochs in all.
        epochs: usize,
        /// Its training loss.
        loss: f64,
    },
    /// The comfort model is ready in `dir`.
    ComfortModel {
        /// The artifact folder.
        dir: &'a Path,
        /// Its metadata.
        meta: &'a ComfortModelMeta,
        /// Trained now.
        fresh: bool,
    },
    /// The comfort map is being classified through ONNX Runtime (`false` once done).
    ClassifyingZone(bool),
    /// The comfort map's figures.
    ComfortMap {
        /// The interaction zone.
        zone: &'a Region,
        /// Its figures.
        report: &'a ComfortMapReport,
    },
    /// Where the comfort-aware value function adds unsafe states.
    ExtraUnsafe(&'a ExtraUnsafeReport),
    /// The `ours` policy is not trained: there is no comfort value function.
    OursSkipped,
    /// Policy runs are about to train.
    Training(&'a TrainingPlan),
    /// A training run (index `run` of the plan) made progress.
    TrainingStep {
        /// Its index.
        run: usize,
        /// The policy and seed.
        id: PolicyId,
        /// Environment steps done.
        step: usize,
        /// The step budget.
        steps: usize,
        /// The latest validation return, when one was measured.
        validation_return: Option<f64>,
    },
    /// Training run `run` ended (well or not).
    TrainingEnded(usize),
    /// A policy is ready in `dir`, with the last point of its curve when trained now.
    Policy {
        /// The artifact folder.
        dir: &'a Path,
        /// Its metadata.
        meta: &'a PolicyMeta,
        /// The last validation point of a fresh run.
        last: Option<&'a CurvePoint>,
        /// Trained now.
        fresh: bool,
    },
    /// The training curves were drawn to this file.
    Curves(&'a Path),
}

/// Where progress goes: called from the training threads too.
pub type Report<'r> = &'r (dyn Fn(Progress<'_>) + Sync);

/// Whether long work should stop at its next safe point (a job canceled, handed back or
/// lost); the command line never stops.
pub type Stop<'s> = &'s (dyn Fn() -> bool + Sync);
