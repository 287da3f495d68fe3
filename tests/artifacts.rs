//! Value-function artifacts: round trip, hash and configuration checks, NumPy compatibility.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::Command;

use cyclesafe::artifact::{self, ArtifactError};
use cyclesafe::config::Config;
use cyclesafe::reach::ValueFunctionName;

fn quick_in(dir: &Path, extra: &[&str]) -> Config {
    let mut o = vec![format!("artifacts.dir={:?}", dir.display().to_string())];
    o.extend(extra.iter().map(|s| s.to_string()));
    Config::load(Some("quick"), None, &o).expect("valid test configuration")
}

fn write_nominal(config: &Config) -> artifact::ValueFunctionMeta {
    let problem = cyclesafe::app::reach_problem(config);
    let game = problem.nominal_game();
    let solution = problem.solve(&game, |_| ControlFlow::Continue(())).expect("solves");
    artifact::write_value_function(
        config.artifacts_dir(),
        ValueFunctionName::Nominal,
        config,
        &problem.grid,
        &problem.model,
        &solution,
        &game,
        artifact::FieldOrigin::default(),
    )
    .expect("writes")
}

#[test]
fn a_box_per_node_round_trips_and_a_corrupt_box_file_is_refused() {
    use cyclesafe::reach::sets::{Interval, Region};
    let dir = tempfile::tempdir().unwrap();
    let config = quick_in(dir.path(), &[]);
    let problem = cyclesafe::app::reach_problem(&config);
    let zone = Region { bounds: [Some(Interval::new(-5.0, 5.0)), None, Some(Interval::new(-2.0, 2.0))] };
    let game = problem.game(problem.field_of_regions(&[zone]));
    let solution = problem.solve(&game, |_| ControlFlow::Continue(())).expect("solves");
    let name = ValueFunctionName::Comfort;
    let write = |game: &cyclesafe::reach::Game| {
        let origin = artifact::FieldOrigin::default();
        artifact::write_value_function(
            dir.path(),
            name,
            &config,
            &problem.grid,
            &problem.model,
            &solution,
            game,
            origin,
        )
    };
    let meta = write(&game).expect("writes");
    assert_eq!(meta.cyclist_boxes, vec![problem.nominal, problem.startled]);
    let (vf, _) = artifact::load_value_function(dir.path(), name, &config).unwrap();
    assert_eq!(vf.cyclist(), Some(game.cyclist()), "the boxes come back node for node");
    // (dx, v_c, dy, v): the relative state (0, 0, 0) at 6 m/s, and 30 m ahead.
    assert_eq!(vf.cyclist_box_at(&[0.0, 6.0, 0.0, 5.0]), Some(&problem.startled));
    assert_eq!(vf.cyclist_box_at(&[30.0, 6.0, 0.0, 5.0]), Some(&problem.nominal));
    let boxes = artifact::value_artifact::cyclist_path(dir.path(), name);
    let mut bytes = std::fs::read(&boxes).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&boxes, &bytes).unwrap();
    let err = artifact::load_value_function(dir.path(), name, &config).unwrap_err();
    assert!(matches!(err, ArtifactError::HashMismatch { .. }), "{err}");
    std::fs::remove_file(&boxes).unwrap();
    let err = artifact::load_value_function(dir.path(), name, &config).unwrap_err();
    assert!(matches!(err, ArtifactError::Missing { .. }), "{err}");
    // A nominal game written over it leaves no stale box file behind.
    write(&game).unwrap();
    let nominal = problem.nominal_game();
    write(&nominal).unwrap();
    assert!(!boxes.exists());
    let (vf, _) = artifact::load_value_function(dir.path(), name, &config).unwrap();
    assert_eq!(vf.cyclist(), Some(nominal.cyclist()));
}

#[test]
fn round_trip_keeps_values_and_records_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let config = quick_in(dir.path(), &[]);
    let meta = write_nominal(&config);
    let (vf, loaded) = artifact::load_value_function(dir.path(), ValueFunctionName::Nominal, &config).unwrap();
    assert_eq!(loaded, meta);
    assert_eq!(vf.grid().shape(), [31, 6, 9, 7]);
    assert_eq!((meta.game.as_str(), meta.converged), ("speed-4d", Some(true)));
    assert_eq!(meta.axis_order, ["dx", "vc", "dy", "v"]);
    assert!(
        meta.convergence.last().is_some_and(|c| c.1 < config.reachability.speed.tolerance),
        "{:?}",
        meta.convergence
    );
    assert_eq!(vf.horizon(), meta.horizon);
    assert_eq!(meta.config, serde_json::to_value(&config).unwrap());
    assert_eq!(meta.dtype, "float32");
    assert!(meta.time_steps > 0 && meta.wall_time_s > 0.0);
    assert!((meta.unsafe_volume_fraction - vf.unsafe_fraction()).abs() < 1e-12);
    assert!(meta.unsafe_volume_fraction > 0.0 && meta.unsafe_volume_fraction < 0.5);
    // The recorded hash is the sha256 of the file as it is on disk.
    let (npy, _) = artifact::value_paths(dir.path(), ValueFunctionName::Nominal);
    let bytes = std::fs::read(&npy).unwrap();
    use sha2::Digest;
    assert_eq!(format!("{:x}", sha2::Sha256::digest(&bytes)), meta.npy_sha256);
}

#[test]
fn missing_artifact_says_how_to_make_it() {
    let dir = tempfile::tempdir().unwrap();
    let config = quick_in(dir.path(), &[]);
    let err = artifact::load_value_function(dir.path(), ValueFunctionName::Nominal, &config).unwrap_err();
    assert!(matches!(err, ArtifactError::Missing { .. }));
    assert!(err.to_string().contains("cyclesafe precompute"), "{err}");
}

#[test]
fn corrupt_array_is_detected_by_its_hash() {
    let dir = tempfile::tempdir().unwrap();
    let config = quick_in(dir.path(), &[]);
    write_nominal(&config);
    let (npy, _) = artifact::value_paths(dir.path(), ValueFunctionName::Nominal);
    let mut bytes = std::fs::read(&npy).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x40;
    std::fs::write(&npy, bytes).unwrap();
    let err = artifact::load_value_function(dir.path(), ValueFunctionName::Nominal, &config).unwrap_err();
    assert!(matches!(err, ArtifactError::HashMismatch { .. }), "{err}");
    assert!(err.to_string().contains("corrupt"), "{err}");
}

#[test]
fn truncated_sidecar_is_invalid_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let config = quick_in(dir.path(), &[]);
    write_nominal(&config);
    let (_, json) = artifact::value_paths(dir.path(), ValueFunctionName::Nominal);
    let text = std::fs::read_to_string(&json).unwrap();
    std::fs::write(&json, &text[..text.len() / 2]).unwrap();
    let err = artifact::load_value_function(dir.path(), ValueFunctionName::Nominal, &config).unwrap_err();
    assert!(matches!(err, ArtifactError::Invalid { .. }), "{err}");
}

#[test]
fn configuration_mismatch_names_the_keys() {
    let dir = tempfile::tempdir().unwrap();
    let config = quick_in(dir.path(), &[]);
    write_nominal(&config);
    let other = quick_in(dir.path(), &["reachability.cfl=0.5", "dynamics.vehicle.accel=[-5.0, 2.0]"]);
    let err = artifact::load_value_function(dir.path(), ValueFunctionName::Nominal, &other).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, ArtifactError::ConfigMismatch { .. }), "{msg}");
    assert!(msg.contains("reachability.cfl: 0.75 -> 0.5"), "{msg}");
    assert!(msg.contains("dynamics.vehicle.accel"), "{msg}");
    // Keys the nominal value does not depend on do not invalidate it.
    let unrelated = quick_in(dir.path(), &["dqn.learning_rate=0.001"]);
    assert!(artifact::load_value_function(dir.path(), ValueFunctionName::Nominal, &unrelated).is_ok());
}

fn project_python() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = root.join(".cache/venv/bin/python");
    assert!(python.exists(), "{} is missing: run scripts/setup.sh (the README's test command does)", python.display());
    python
}

#[test]
fn numpy_loads_the_array_as_it_is() {
    let dir = tempfile::tempdir().unwrap();
    let config = quick_in(dir.path(), &[]);
    let meta = write_nominal(&config);
    let (npy, json) = artifact::value_paths(dir.path(), ValueFunctionName::Nominal);
    let (vf, _) = artifact::load_value_function(dir.path(), ValueFunctionName::Nominal, &config).unwrap();
    let probe = vf.values()[[7, 3, 2, 4]];
    let script = r#"
import json, sys, numpy as np
a = np.load(sys.argv[1])
meta = json.load(open(sys.argv[2]))
assert a.dtype == np.float32, a.dtype
assert a.flags["C_CONTIGUOUS"]
assert list(a.shape) == [ax["nodes"] for ax in meta["grid"]["axes"]], a.shape
print(repr(float(a[7, 3, 2, 4])), int((a <= 0).sum()))
"#;
    let out = Command::new(project_python()).arg("-c").arg(script).arg(&npy).arg(&json).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let mut parts = text.split_whitespace();
    let value: f32 = parts.next().unwrap().parse().unwrap();
    let unsafe_nodes: usize = parts.next().unwrap().parse().unwrap();
    assert_eq!(value, probe);
    let expected = (meta.unsafe_volume_fraction * vf.grid().len() as f64).round() as usize;
    assert_eq!(unsafe_nodes, expected);
}
