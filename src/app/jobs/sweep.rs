//! The `sweep` kind: a coordinator. For each configuration it enqueues, as children, first
//! the value functions (and comfort model) the policies need, then one `train-policy` per
//! policy and seed; it waits for each stage, reports progress as children done, cancels
//! its children when canceled, and fails when one fails. Taken over after its process
//! died, it finds the children already enqueued and enqueues only the missing ones.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::kinds::{JobSpec, Kind};
use super::solve_value::SolveValue;
use super::train_policy::TrainPolicy;
use super::{JobEnv, configured, memory, needs_comfort};
use crate::config::Config;
use crate::jobs::runner::{JobEnd, Lease, Outcome};
use crate::jobs::{Job, JobState, NamedConfiguration, Standing};
use crate::nav::PolicyName;
use crate::reach::ValueFunctionName;
use crate::store::{StoreError, jobs};

/// A seed sweep: one `train-policy` child per policy, seed and configuration (after the
/// value functions and comfort model each configuration needs); succeeds when they all
/// have.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    /// The policies (one listed twice counts once).
    #[schema(min_items = 1)]
    pub policies: Vec<PolicyName>,
    /// The seeds of each (one listed twice counts once).
    #[serde(deserialize_with = "crate::app::jobs::fields::whole::many")]
    #[schema(min_items = 1, max_items = 1000)]
    pub seeds: Vec<u64>,
    /// Named configurations (default: the replica's configuration alone).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    #[schema(value_type = crate::jobs::Configurations)]
    pub configurations: BTreeMap<String, BTreeMap<String, serde_json::Value>>,
}

impl Kind for Sweep {
    const NAME: &'static str = "sweep";
    const USES_CPU: bool = false;

    fn normalized(mut self) -> Self {
        fn once<T: PartialEq + Copy>(v: &mut Vec<T>) {
            let mut seen = Vec::with_capacity(v.len());
            v.retain(|x| {
                if seen.contains(x) {
                    false
                } else {
                    seen.push(*x);
                    true
                }
            });
        }
        once(&mut self.policies);
        once(&mut self.seeds);
        self
    }

    fn check(&self, base: &Config) -> Result<(), (&'static str, String)> {
        let Self { policies, seeds, configurations } = self;
        if policies.is_empty() {
            return Err(("policies", "name at least one policy".into()));
        }
        if seeds.is_empty() || seeds.len() > 1000 {
            return Err(("seeds", "give 1 to 1000 seeds".into()));
        }
        for named in self::configurations(configurations) {
            let (config, _) =
                configured(base, Some(&named), None).map_err(|e| ("configurations", format!("{}: {e}", named.name)))?;
            if policies.contains(&PolicyName::Ours) {
                needs_comfort(&config, "the ours policy")
                    .map_err(|e| ("configurations", format!("{}: {e}", named.name)))?;
            }
            for policy in policies {
                let bytes = super::TrainingWork::Policy(*policy, 0).memory_bytes(&config);
                memory::within_budget(base, &format!("{}: training {}", named.name, policy.as_str()), bytes)
                    .map_err(|e| ("configurations", e))?;
            }
        }
        Ok(())
    }

    /// Its children, both stages: admitted with it, and counted against the queues' bounds.
    fn planned(&self, config: &Config) -> Vec<JobSpec> {
        planned(config, &self.policies, &self.seeds, &self.configurations)
    }

    async fn run(self, env: Arc<JobEnv>, lease: Lease, _job: Job) -> Outcome {
        run(&env, &lease, &self.policies, &self.seeds, &self.configurations).await
    }
}

impl Sweep {
    /// The sweep that makes the configured set of `config` (the one `cyclesafe precompute`
    /// makes): every policy served (fisac19, and ours with a comfort map), with the
    /// configured seeds, under the process's own configuration.
    pub fn configured(config: &Config) -> Self {
        Self {
            policies: crate::app::configured::served_policies(config),
            seeds: crate::nav::training_seeds(&config.dqn).collect(),
            configurations: BTreeMap::new(),
        }
    }
}

/// The configurations of a sweep: its named ones, or the process's own (`default`).
pub fn configurations(named: &BTreeMap<String, BTreeMap<String, serde_json::Value>>) -> Vec<NamedConfiguration> {
    if named.is_empty() {
        return vec![NamedConfiguration { name: "default".into(), set: BTreeMap::new() }];
    }
    named.iter().map(|(name, set)| NamedConfiguration { name: name.clone(), set: set.clone() }).collect()
}

/// A configuration as a child carries it (none for the default).
fn carried(c: &NamedConfiguration) -> Option<NamedConfiguration> {
    (!c.is_default()).then(|| c.clone())
}

/// A sweep's plan over `base` (also what `cyclesafe precompute` runs, in-process): first the
/// value stage, then the training stage; every job of a stage may run at once.
pub fn stages(
    base: &crate::config::Config,
    policies: &[PolicyName],
    seeds: &[u64],
    configs: &[NamedConfiguration],
) -> [Vec<JobSpec>; 2] {
    [value_stage(base, policies, configs), training_stage(policies, seeds, configs)]
}

/// Every child a sweep of `policies`, `seeds` and `named` configurations over `base`
/// enqueues, both stages (what admission counts against the queue's bound).
pub fn planned(
    base: &crate::config::Config,
    policies: &[PolicyName],
    seeds: &[u64],
    named: &BTreeMap<String, BTreeMap<String, serde_json::Value>>,
) -> Vec<JobSpec> {
    stages(base, policies, seeds, &configurations(named)).into_iter().flatten().collect()
}

/// The children of the first stage: per configuration, the value functions its runs and
/// their evaluation need: the comfort-aware one wherever the configuration has a comfort map
/// (`ours` is rewarded with it, and Table I scores every run, fisac19's too, by both; it
/// makes the nominal one and the comfort model on its way), else the nominal one.
fn value_stage(base: &crate::config::Config, policies: &[PolicyName], configs: &[NamedConfiguration]) -> Vec<JobSpec> {
    configs
        .iter()
        .map(|c| {
            let comfort = match super::configured(base, carried(c).as_ref(), None) {
                Ok((config, _)) => config.comfort.map != crate::comfort::ComfortMapSource::None,
                // Admission refuses such a configuration; a plan of one needs what ours needs.
                Err(_) => policies.contains(&PolicyName::Ours),
            };
            let function = if comfort { ValueFunctionName::Comfort } else { ValueFunctionName::Nominal };
            SolveValue { function, configuration: carried(c) }.into()
        })
        .collect()
}

/// The children of the second stage: one run per configuration, policy and seed.
fn training_stage(policies: &[PolicyName], seeds: &[u64], configs: &[NamedConfiguration]) -> Vec<JobSpec> {
    let mut specs = Vec::new();
    for c in configs {
        for &policy in policies {
            for &seed in seeds {
                specs.push(TrainPolicy { policy, seed, budget: None, configuration: carried(c) }.into());
            }
        }
    }
    specs
}

async fn run(
    env: &JobEnv,
    lease: &Lease,
    policies: &[PolicyName],
    seeds: &[u64],
    named: &BTreeMap<String, BTreeMap<String, serde_json::Value>>,
) -> Outcome {
    if policies.is_empty() || seeds.is_empty() {
        return Err("a sweep needs at least one policy and one seed".into());
    }
    let configs = configurations(named);
    let stages = stages(&env.config, policies, seeds, &configs);
    let total: usize = stages.iter().map(Vec::len).sum();
    let mut done_before = 0;
    for (k, stage) in stages.iter().enumerate() {
        // Only the sweep's holder enqueues (one whose lease lapsed might otherwise enqueue
        // beside the process that took the sweep over).
        if lease.standing() != Standing::Held {
            return Ok(JobEnd::Canceled(format!("stopped before stage {} of 2", k + 1)));
        }
        // Retried whole while the store is away: it enqueues only what is missing.
        let children = crate::store::retrying("enqueuing children", super::STORE_PATIENCE, || {
            enqueue_missing(env, lease.id(), stage)
        })
        .await
        .map_err(|e| e.to_string())?;
        match follow(env, lease, &children, done_before, total).await? {
            Followed::Succeeded => done_before += children.len(),
            Followed::Stopped(end) => return Ok(end),
            Followed::Failed(failed) => {
                cancel_all(env, &children).await;
                return Err(format!(
                    "stage {} of 2: child job {} ({}) failed: {}",
                    k + 1,
                    failed.id,
                    failed.kind,
                    failed.message.unwrap_or_default()
                ));
            }
        }
    }
    // The process's own configuration makes a set a replica may switch to, when the sweep
    // trained the runs that set is made of (the configured seeds of every policy served).
    let served = crate::app::configured::served_policies(&env.config);
    let covers = served.iter().all(|p| policies.contains(p))
        && crate::nav::training_seeds(&env.config.dqn).all(|s| seeds.contains(&s));
    let published = if !configs.iter().any(NamedConfiguration::is_default) {
        serde_json::json!({"artifact_set": null, "why": "no configuration of the sweep is the process's own"})
    } else if !covers {
        serde_json::json!({"artifact_set": null, "why": "the sweep's runs are not the configured ones (dqn.seed, dqn.seeds)"})
    } else {
        let root = std::path::Path::new("");
        let by = format!("sweep {}", lease.id());
        let made = async {
            env.storage.pull(env.config.artifacts_dir(), root).await?;
            crate::app::sets::publish(&env.config, &env.storage, &env.store, &by).await
        };
        match made.await {
            Ok((set, new)) => serde_json::json!({"artifact_set": set.id, "new": new}),
            Err(e) => serde_json::json!({"artifact_set": null, "why": format!("{e:#}")}),
        }
    };
    let result = serde_json::json!({
        "published": published,
        "children": total,
        "configurations": configs.iter().map(|c| (c.name.clone(), serde_json::json!(c.set))).collect::<BTreeMap<_, _>>(),
        "policies": policies,
        "seeds": seeds,
    });
    let message = format!(
        "{} runs trained ({} configuration(s) x {} polic(ies) x {} seed(s)), {} children in all",
        total - stages[0].len(),
        configs.len(),
        policies.len(),
        seeds.len(),
        total
    );
    Ok(JobEnd::Done(message, result))
}

/// The ids of this stage's children: those already enqueued (a sweep taken over) and the
/// ones created now.
async fn enqueue_missing(env: &JobEnv, parent: &str, stage: &[JobSpec]) -> Result<Vec<String>, StoreError> {
    let existing = jobs::children(&env.store, parent).await?;
    let mut ids = Vec::with_capacity(stage.len());
    for spec in stage {
        // A child that was canceled or failed with an earlier attempt of the sweep is not
        // reused: the stage runs it again.
        let reusable = existing.iter().find(|j| {
            JobSpec::of(j).is_ok_and(|s| &s == spec) && !matches!(j.state, JobState::Failed | JobState::Canceled)
        });
        match reusable {
            Some(j) => ids.push(j.id.clone()),
            None => ids.push(jobs::create_child(&env.store, spec.new_job(&spec.parameters()), parent).await?),
        }
    }
    Ok(ids)
}

enum Followed {
    Succeeded,
    Stopped(JobEnd),
    Failed(Box<Job>),
}

/// Waits until every child of a stage has ended, reporting progress as children done.
async fn follow(
    env: &JobEnv,
    lease: &Lease,
    ids: &[String],
    done_before: usize,
    total: usize,
) -> Result<Followed, String> {
    loop {
        // One query per look, however many children. A store that does not answer (a
        // restart) is asked again at the next look; the lease's renewal says when to give up.
        let mut children = match jobs::children(&env.store, lease.id()).await {
            Ok(children) => children,
            Err(e) => {
                tracing::warn!(job = %lease.id(), "cannot read the sweep's children: {e}; looking again");
                if lease.standing() == Standing::Held {
                    tokio::time::sleep(Duration::from_secs(1)).await;
                    continue;
                }
                return Ok(Followed::Stopped(JobEnd::Canceled("stopped following: its lease was lost".into())));
            }
        };
        let mut done = 0;
        for id in ids {
            let k = children.iter().position(|j| &j.id == id);
            let job = children.swap_remove(k.ok_or_else(|| format!("child job {id} vanished from the store"))?);
            match job.state {
                JobState::Succeeded => done += 1,
                JobState::Failed | JobState::Canceled => return Ok(Followed::Failed(Box::new(job))),
                _ => {}
            }
        }
        if done == ids.len() {
            return Ok(Followed::Succeeded);
        }
        let message = format!("{} of {total} children done", done_before + done);
        match lease.progress((done_before + done) as f64 / total as f64, &message).await {
            Standing::Held => {}
            Standing::CancelRequested => {
                cancel_all(env, ids).await;
                return Ok(Followed::Stopped(JobEnd::Canceled(format!("canceled with {message}; children canceled"))));
            }
            // Handed back or taken over: the children go on; whoever holds the sweep follows them.
            Standing::Releasing | Standing::Lost => {
                return Ok(Followed::Stopped(JobEnd::Canceled(format!("stopped following at {message}"))));
            }
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}

async fn cancel_all(env: &JobEnv, ids: &[String]) {
    for id in ids {
        if let Err(e) = jobs::request_cancel(&env.store, id).await {
            tracing::warn!("cannot cancel child job {id}: {e}");
        }
    }
}
