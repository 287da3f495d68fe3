//! Navigation policies: the exported Q-network served by ONNX Runtime agrees with candle, and
//! the policy artifact is verified when loaded.

use std::ops::ControlFlow;

use cyclesafe::artifact::ArtifactError;
use cyclesafe::artifact::policy_artifact::{INPUT, OUTPUT, PolicyToWrite, load_policy, read_curve, write_policy};
use cyclesafe::config::Config;
use cyclesafe::nav::PolicyId;
use cyclesafe::nav::dqn::{TrainedQ, TrainingInput, train};
use cyclesafe::nav::env::{AvState, Road};
use cyclesafe::nav::{NavSettings, OBSERVATION, PolicyName, QFunction, Scenario};
use cyclesafe::onnx::export_mlp;
use cyclesafe::reach::ValueFunction;
use cyclesafe::reach::grid::{Axis, Grid};
use ndarray::Array2;
use rand::{Rng, SeedableRng};

fn scenarios(n: usize, seed: u64) -> Vec<Scenario> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let (v, c, gap) = (rng.random_range(8.0..14.0), rng.random_range(2.0..6.0), rng.random_range(15.0..30.0));
            let times: Vec<f64> = (0..=40).map(|i| i as f64 * 0.1).collect();
            let cyclist = times.iter().map(|&t| [gap + c * t, -1.0, c]).collect();
            let human = times.iter().map(|&t| AvState { x: v * t, y: 0.0, v, yaw: 0.0 }).collect();
            Scenario::from_tracks(
                times,
                cyclist,
                human,
                Road { left_line: 1.75, right_line: -1.75, left_limit: 5.25 },
                18.0,
            )
        })
        .collect()
}

fn trained(config: &Config) -> (TrainedQ, NavSettings) {
    let grid = Grid::new(vec![Axis::new(-20.0, 40.0, 31), Axis::new(-10.0, 10.0, 21), Axis::new(-4.0, 4.0, 9)]);
    let values = grid.map_states(|s| (s[0].hypot(s[2]) - 1.0) as f32);
    let model = cyclesafe::reach::Model::Paper { vehicle: config.dynamics.vehicle.input_box() };
    let vf = ValueFunction::new(grid, model, values, 1.0, 3.0);
    let nav = NavSettings::from_config(config);
    let (train_set, validation) = (scenarios(16, 1), scenarios(4, 2));
    let mut dqn = config.dqn.clone();
    dqn.max_steps = 1500;
    dqn.eval_every = 500;
    dqn.learning_starts = 200;
    let input = TrainingInput { train: &train_set, validation: &validation, value: &vf, nav: &nav, dqn: &dqn };
    (train(&input, |_| ControlFlow::Continue(())).unwrap(), nav)
}

#[test]
fn onnx_runtime_and_candle_agree_on_q_values_to_1e_5() {
    let config = Config::quick();
    let (t, nav) = trained(&config);
    let onnx = export_mlp(&t.net.dense_layers(), INPUT, OUTPUT, "test");
    let served = cyclesafe::onnx::OnnxMlp::from_bytes(&onnx, OBSERVATION).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    for batch in [1, 7, 300] {
        let x = Array2::from_shape_fn((batch, OBSERVATION), |_| rng.random_range(-2.0f32..2.0));
        let a = t.net.q_values(x.view()).unwrap();
        let b = served.q_values(x.view()).unwrap();
        assert_eq!(a.dim(), (batch, nav.actions.len()));
        let worst = a.iter().zip(b.iter()).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-5, "batch {batch}: max |dQ| = {worst}");
    }
}

#[test]
fn policy_artifact_round_trip_and_tampering() {
    let config = Config::quick();
    let (t, nav) = trained(&config);
    let dir = tempfile::tempdir().unwrap();
    let onnx = export_mlp(&t.net.dense_layers(), INPUT, OUTPUT, "test");
    let ours = PolicyId { name: PolicyName::Ours, seed: 7 };
    let write = PolicyToWrite {
        id: ours,
        onnx: &onnx,
        actions: &nav.actions,
        value_sha256: "abc",
        data_fingerprint: "fp",
        training: &t.summary,
        curve: &t.curve,
    };
    write_policy(dir.path(), &config, &write).unwrap();
    let loaded = load_policy(dir.path(), ours, &config, "abc", None).unwrap();
    assert_eq!(loaded.meta.actions.len(), nav.actions.len());
    assert_eq!(read_curve(dir.path(), ours).unwrap(), t.curve);
    // Another value function, another configuration, a missing file, a changed byte.
    assert!(matches!(load_policy(dir.path(), ours, &config, "def", None), Err(ArtifactError::ConfigMismatch { .. })));
    let mut other = config.clone();
    other.dqn.gamma = 0.9;
    let err = load_policy(dir.path(), ours, &other, "abc", None).unwrap_err();
    assert!(err.to_string().contains("dqn.gamma"), "{err}");
    for missing in [PolicyId { name: PolicyName::Fisac19, seed: 7 }, PolicyId { name: PolicyName::Ours, seed: 8 }] {
        assert!(matches!(load_policy(dir.path(), missing, &config, "abc", None), Err(ArtifactError::Missing { .. })));
    }
    // How many seeds are configured does not matter to one run; its own seed is recorded.
    let mut more = config.clone();
    more.dqn.seeds += 3;
    assert_eq!(load_policy(dir.path(), ours, &more, "abc", None).unwrap().meta.seed, 7);
    // Events other than those it was trained on.
    let err = load_policy(dir.path(), ours, &config, "abc", Some("other")).unwrap_err();
    assert!(err.to_string().contains("training events: fp -> other"), "{err}");
    let path = dir.path().join("policy_ours_seed7.onnx");
    let mut bytes = std::fs::read(&path).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x55;
    std::fs::write(&path, bytes).unwrap();
    assert!(matches!(load_policy(dir.path(), ours, &config, "abc", None), Err(ArtifactError::HashMismatch { .. })));
}
