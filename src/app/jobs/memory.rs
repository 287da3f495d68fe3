//! What a training job's process needs in memory, estimated before it is queued
//! (docs/security.md, "Jobs"): a job whose estimate exceeds `service.job_memory_mib` is
//! refused at submission, and every training job runs in a child process limited to that
//! budget, so that one that needs more than estimated fails alone.
//!
//! The estimates count the large arrays: the solver's buffers and tube
//! ([`crate::reach::solver::memory_bytes`]), a loaded value function (values, gradient and
//! tube), the replay buffer of a DQN run, and [`BASE_BYTES`] for the rest (the process,
//! ONNX Runtime, the events and the comfort model's data).

use crate::config::Config;
use crate::nav::PolicyName;
use crate::nav::env::OBSERVATION;
use crate::reach::solver::memory_bytes;

use super::super::precompute::Upto;

/// What a job's process holds beside its large arrays [bytes].
pub const BASE_BYTES: u64 = 256 << 20;

/// The grid's shape and the most slices of `config`'s value functions.
fn grid_and_horizons(config: &Config) -> (Vec<usize>, usize) {
    let r = &config.reachability;
    (r.axes().iter().map(|a| a.nodes).collect(), r.slices())
}

/// A value function as loaded (f32 values, a gradient array per axis, the nodes' times to
/// unsafe and the tube's slices) [bytes].
fn loaded_value(shape: &[usize], slices: usize) -> u64 {
    let nodes: u64 = shape.iter().map(|&n| n as u64).product();
    4 * nodes * (2 + shape.len() as u64 + slices as u64)
}

/// Making the value functions (and comfort model) up to `upto`: a solve, with the nominal
/// value function loaded beside the comfort-aware solve.
pub fn values(config: &Config, upto: Upto) -> u64 {
    let (shape, horizons) = grid_and_horizons(config);
    let solve = memory_bytes(&shape, horizons);
    let beside = if upto > Upto::Nominal { loaded_value(&shape, horizons) } else { 0 };
    BASE_BYTES + solve + beside
}

/// One DQN run of `policy`: its value function loaded (both when the comfort-aware one has to
/// be made first) and the replay buffer.
pub fn policy(config: &Config, policy: PolicyName) -> u64 {
    let (shape, horizons) = grid_and_horizons(config);
    // A transition: the observation and the next one, the action, the reward, the discount.
    let transition = (2 * OBSERVATION as u64 + 3) * 4;
    let training = BASE_BYTES + loaded_value(&shape, horizons) + config.dqn.replay_capacity as u64 * transition;
    training.max(values(config, Upto::for_policy(policy)))
}

/// An evaluation of a configuration's runs: both value functions loaded beside the process's
/// own (the policies are small).
pub fn evaluation(config: &Config) -> u64 {
    let (shape, horizons) = grid_and_horizons(config);
    BASE_BYTES + 2 * loaded_value(&shape, horizons)
}

/// `bytes` in MiB, rounded up.
pub fn mib(bytes: u64) -> u64 {
    bytes.div_ceil(1 << 20)
}

/// Refuses work estimated at `bytes` past the budget of `process` (the configuration of the
/// process that admits the job; a job's own overrides cannot raise it): the message says
/// what it needs and which setting bounds it.
pub fn within_budget(process: &Config, what: &str, bytes: u64) -> Result<(), String> {
    let budget = process.service.job_memory_mib;
    if mib(bytes) > budget {
        return Err(format!(
            "{what} needs about {} MiB of memory, more than service.job_memory_mib = {budget} MiB; use a smaller grid \
             or replay buffer, or raise the budget",
            mib(bytes)
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimates_grow_with_the_grid_and_the_replay_buffer() {
        let quick = Config::quick();
        let big = quick
            .with_overrides(&[
                "reachability.game=\"paper-3d\"",
                "reachability.paper.grid.dx={ min = -20.0, max = 40.0, nodes = 2049 }",
                "reachability.paper.grid.dv={ min = -20.0, max = 10.0, nodes = 2049 }",
                "reachability.paper.grid.dy={ min = -4.0, max = 4.0, nodes = 47 }",
            ])
            .unwrap();
        // 197 M nodes and their tube: far past any budget this machine has.
        assert!(values(&big, Upto::Nominal) > 24 << 30, "{}", mib(values(&big, Upto::Nominal)));
        assert!(within_budget(&big, "solving it", values(&big, Upto::Nominal)).unwrap_err().contains("job_memory_mib"));
        assert!(within_budget(&quick, "solving it", values(&quick, Upto::Comfort)).is_ok());
        let replay = quick.with_overrides(&["dqn.replay_capacity=100000000"]).unwrap();
        assert!(policy(&replay, PolicyName::Fisac19) > policy(&quick, PolicyName::Fisac19) + (6 << 30));
    }
}
