//! The comfort model: training on generated events, ONNX export, agreement of the trained
//! network and ONNX Runtime (Rust and Python), the reference detectors, the comfort map (its
//! interaction zone and its symmetry) and the comfort-aware value function.

use std::ops::ControlFlow;

use ndarray::Dimension;
use std::path::Path;
use std::process::Command;
use std::sync::OnceLock;

use cyclesafe::artifact::{self, ArtifactError};
use cyclesafe::comfort::features::mirrored;
use cyclesafe::comfort::{ComfortLabel, ComfortModel, Sample, TrainedComfort, train_comfort};
use cyclesafe::config::Config;
use cyclesafe::data::event::CyclistEvent;
use cyclesafe::data::{spmd, synthetic};
use cyclesafe::onnx::OnnxMlp;
use cyclesafe::reach::{DisturbanceField, ValueFunction};
use ndarray::Array2;

struct Fixture {
    config: Config,
    nominal: ValueFunction,
    trained: TrainedComfort,
}

/// One trained quick model shared by the tests (training is the slow part).
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| train(Config::quick()))
}

/// A model on the paper's raw features `(dx, dv, dy, da)`, mirrored: its scores are
/// symmetrised explicitly.
fn raw_fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        train(Config::quick().with_overrides(&["comfort.features=[\"dx\", \"dv\", \"dy\", \"da\"]"]).unwrap())
    })
}

fn train(config: Config) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    synthetic::generate(dir.path(), &cyclesafe::data::GeneratorConfig::plain(300, 21), |_| {}).unwrap();
    let (events, _) =
        spmd::read_spmd_dir(dir.path(), &config.data, &cyclesafe::data::spmd::plain_open, &|_, _, _, _| {}).unwrap();
    let kept: Vec<&CyclistEvent> = events.iter().filter(|e| e.dropped_by.is_none()).collect();
    let n = kept.len();
    let (train, rest) = kept.split_at(n * 6 / 10);
    let (val, test) = rest.split_at(rest.len() / 2);
    let problem = cyclesafe::app::reach_problem(&config);
    let game = problem.nominal_game();
    let nominal = problem.solved(&problem.solve(&game, |_| ControlFlow::Continue(())).unwrap(), &game);
    let trained = train_comfort(&config.comfort, &nominal, train, val, test, |_, _, _| {}).unwrap();
    Fixture { config, nominal, trained }
}

fn probe_rows() -> Vec<Sample> {
    (0..257)
        .map(|i| {
            let t = i as f32 / 256.0;
            [-15.0 + 50.0 * t, -8.0 + 14.0 * t, -3.0 + 6.0 * (t * 7.0).fract(), -2.0 + 3.0 * (t * 3.0).fract()]
        })
        .collect()
}

#[test]
fn training_reports_balance_loss_and_metrics() {
    let r = &fixture().trained.report;
    assert!(
        r.balance_augmented.safe + r.balance_augmented.dangerous
            > r.balance_observed.safe + r.balance_observed.dangerous
    );
    assert_eq!(r.loss.train.len(), fixture().config.comfort.autoencoder.epochs);
    assert!(r.loss.train.last().unwrap() < &r.loss.train[0], "{:?}", r.loss.train);
    for m in [&r.validation, &r.test, &r.test_observed] {
        assert!(
            (0.0..=1.0).contains(&m.precision) && (0.0..=1.0).contains(&m.recall) && (0.0..=1.0).contains(&m.roc_auc)
        );
    }
    // The labels are the rule's, so the rule is perfect on them whenever there are dangerous states.
    if r.test.positives > 0 {
        assert_eq!((r.test_rule_nominal.precision, r.test_rule_nominal.recall), (1.0, 1.0));
    }
    assert!(fixture().trained.threshold > 0.0);
}

#[test]
fn onnx_runtime_agrees_with_the_trained_network_to_1e_5() {
    for f in [fixture(), raw_fixture()] {
        let rows = f.trained.inputs.rows(&probe_rows());
        let width = f.trained.inputs.width();
        let trained = f.trained.autoencoder.reconstruct(rows.view());
        let mlp = OnnxMlp::from_bytes(&f.trained.onnx, width).expect("ONNX Runtime loads the exported model");
        let ort = mlp.run(rows.view()).unwrap();
        let worst = (&trained - &ort).iter().fold(0.0f32, |m, d| m.max(d.abs()));
        assert!(worst <= 1e-5, "max |trained - ort| = {worst}");
        // Dynamic batch dimension.
        for n in [1, 7, 4096] {
            let x = Array2::from_shape_fn((n, width), |(i, d)| rows[[i % rows.nrows(), d]]);
            assert_eq!(mlp.run(x.view()).unwrap().dim(), (n, width));
        }
        assert!(mlp.run(Array2::<f32>::zeros((3, width + 1)).view()).is_err(), "wrong width is an error");
    }
}

#[test]
fn python_onnxruntime_loads_the_model_and_agrees() {
    let f = fixture();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.onnx");
    std::fs::write(&path, &f.trained.onnx).unwrap();
    let probes: Vec<Sample> = probe_rows().into_iter().take(16).collect();
    let x = f.trained.inputs.rows(&probes);
    let trained = f.trained.autoencoder.reconstruct(x.view());
    let rows: Vec<Vec<f32>> = x.rows().into_iter().map(|r| r.to_vec()).collect();
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join(".cache/venv/bin/python");
    assert!(python.exists(), "run scripts/setup.sh first (the README's test command does)");
    let script = r#"
import json, sys
import numpy as np, onnxruntime as ort
s = ort.InferenceSession(sys.argv[1], providers=["CPUExecutionProvider"])
x = np.array(json.loads(sys.argv[2]), dtype=np.float32)
(y,) = s.run(None, {s.get_inputs()[0].name: x})
print(json.dumps(y.tolist()))
"#;
    let out = Command::new(python)
        .arg("-c")
        .arg(script)
        .arg(&path)
        .arg(serde_json::to_string(&rows).unwrap())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let y: Vec<Vec<f32>> = serde_json::from_slice(&out.stdout).unwrap();
    for (a, b) in trained.rows().into_iter().zip(&y) {
        for (u, v) in a.iter().zip(b) {
            assert!((u - v).abs() <= 1e-5, "{a:?} vs {b:?}");
        }
    }
}

#[test]
fn classification_thresholds_the_symmetrised_error() {
    for f in [fixture(), raw_fixture()] {
        let t = &f.trained;
        let model = ComfortModel::new(&t.onnx, t.inputs.clone(), t.threshold).unwrap();
        let rows = probe_rows();
        let out = model.classify(&rows).unwrap();
        let errors = t.inputs.score(&rows, |x| t.autoencoder.errors(x));
        for (c, e) in out.iter().zip(errors) {
            assert!((f64::from(c.error) - e).abs() <= 1e-5);
            assert_eq!(c.label == ComfortLabel::Outlier, c.error > t.threshold);
        }
        // A state and its mirror image get the same error: the map is symmetric in dy.
        let mirrored: Vec<Sample> = rows.iter().map(|&s| mirrored(s)).collect();
        for (a, b) in out.iter().zip(model.classify(&mirrored).unwrap()) {
            assert!((a.error - b.error).abs() <= 1e-6 * a.error.max(1.0), "{a:?} vs {b:?}");
        }
        // Far from any driving data the cyclist is uncomfortable.
        let far = model.classify(&[[-19.0, 9.5, 3.9, -1.9]]).unwrap();
        assert_eq!(far[0].label, ComfortLabel::Outlier, "{far:?}");
    }
    assert!(raw_fixture().trained.inputs.symmetrise && !fixture().trained.inputs.symmetrise);
}

#[test]
fn reference_detectors_are_reported_on_observed_and_synthetic_states() {
    let r = &fixture().trained.report;
    let names: Vec<&str> = r.detectors.iter().map(|d| d.name.as_str()).collect();
    assert_eq!(names, ["autoencoder", "knn-distance (k = 5)", "isolation-forest"]);
    assert_eq!(r.detectors[0].test_observed, r.test_observed);
    for d in &r.detectors {
        for m in [&d.test_observed, &d.test_synthetic] {
            assert!(m.n > 0 && m.positives > 0 && m.positives < m.n, "{d:?}");
            assert!((0.0..=1.0).contains(&m.f1) && (0.0..=1.0).contains(&m.best_f1), "{d:?}");
        }
    }
    // Trained on safe states only, the autoencoder and the nearest-neighbour distance still
    // rank the dangerous observed test states above the safe ones far better than chance
    // (0.5). On this small fixture the autoencoder measures about 0.75 (0.747 since the
    // tube keeps the minimum over time, which relabels a few states), so the bar is 0.7.
    for d in &r.detectors[..2] {
        assert!(d.test_observed.roc_auc > 0.7, "{}: ROC AUC {}", d.name, d.test_observed.roc_auc);
    }
    assert_eq!(r.test.n, r.test_observed.n + r.test_synthetic.n);
}

#[test]
fn comfort_map_startles_only_in_the_zone_symmetrically_and_enlarges_the_unsafe_set() {
    // The raw features' model: symmetric only because its scores are symmetrised.
    let f = raw_fixture();
    let problem = cyclesafe::app::reach_problem(&f.config);
    let model = ComfortModel::new(&f.trained.onnx, f.trained.inputs.clone(), f.trained.threshold).unwrap();
    let zone = f.config.comfort.zone;
    let field =
        model.comfort_field(&problem.grid, &problem.model, problem.nominal, problem.startled, 5, &zone).unwrap();
    let startled = field.non_first_fraction();
    assert!(startled > 0.0 && startled < 1.0, "startled fraction {startled}");
    let DisturbanceField::PerNode { index, .. } = &field else { panic!("a map per node") };
    let n2 = problem.grid.axes[2].nodes;
    let dim = problem.grid.dim();
    for (n, &b) in index.indexed_iter() {
        let mut n = n.slice().to_vec();
        let s = problem.model.relative(&problem.grid.state(&n)[..dim]);
        assert!(b == 0 || zone.contains(s), "startled outside the zone at {s:?}");
        n[2] = n2 - 1 - n[2];
        assert_eq!(b, index[&n[..]], "asymmetric at {s:?}");
    }
    let comfort = problem.solve(&problem.game(field), |_| ControlFlow::Continue(())).unwrap().values;
    let nominal = f.nominal.values();
    let unsafe_nominal = nominal.iter().filter(|v| **v <= 0.0).count();
    let unsafe_comfort = comfort.iter().filter(|v| **v <= 0.0).count();
    assert!(unsafe_comfort > unsafe_nominal, "{unsafe_comfort} vs {unsafe_nominal}");
}

#[test]
fn comfort_artifact_round_trip_and_tampering() {
    let f = fixture();
    let dir = tempfile::tempdir().unwrap();
    let mut config = f.config.clone();
    config.artifacts.dir = dir.path().display().to_string();
    let meta = artifact::write_comfort_model(dir.path(), &config, &f.trained, "fp").unwrap();
    let (model, loaded) = artifact::load_comfort_model(dir.path(), &config).unwrap();
    assert_eq!(loaded.onnx_sha256, meta.onnx_sha256);
    assert_eq!(loaded.inputs, meta.inputs);
    assert_eq!(loaded.inputs, f.trained.inputs);
    assert_eq!(loaded.report.test.n, meta.report.test.n);
    assert_eq!(model.threshold, f.trained.threshold);
    let (onnx, _) = artifact::comfort_paths(dir.path());
    let mut bytes = std::fs::read(&onnx).unwrap();
    bytes[20] ^= 1;
    std::fs::write(&onnx, bytes).unwrap();
    let err = artifact::load_comfort_model(dir.path(), &config).unwrap_err();
    assert!(matches!(err, ArtifactError::HashMismatch { .. }), "{err}");
    config.comfort.autoencoder.epochs += 1;
    let err = artifact::load_comfort_model(dir.path(), &config).unwrap_err();
    assert!(err.to_string().contains("comfort.autoencoder.epochs"), "{err}");
}
