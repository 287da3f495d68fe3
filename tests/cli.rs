//! The `cyclesafe` binary end to end with the quick profile.

use std::path::Path;
use std::process::{Command, Output};

use cyclesafe::config::Config;

fn cyclesafe(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cyclesafe"))
        .current_dir(dir)
        .env_remove("CYCLESAFE_CONFIG")
        .env_remove("CYCLESAFE_PROFILE")
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn config_show_prints_the_defaults_as_loadable_toml() {
    let dir = tempfile::tempdir().unwrap();
    let out = cyclesafe(dir.path(), &["config", "show"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let path = dir.path().join("shown.toml");
    std::fs::write(&path, stdout(&out)).unwrap();
    assert_eq!(Config::load(None, Some(&path), &[]).unwrap(), Config::defaults());
}

#[test]
fn bad_configuration_fails_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let out = cyclesafe(dir.path(), &["--set", "reachability.cfl=2", "config", "check"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("reachability.cfl"), "{}", stderr(&out));

    std::fs::write(dir.path().join("c.toml"), "[reachability]\nhorizon = 3.0\nhorizn = 2.0\n").unwrap();
    let out = cyclesafe(dir.path(), &["--config", "c.toml", "config", "check"]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("horizn") && err.contains("reachability"), "{err}");

    let out = cyclesafe(dir.path(), &["--config", "missing.toml", "config", "check"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("missing.toml"), "{}", stderr(&out));
}

/// Table I on the test events (the quick profile's artifacts in `d`), stored, exported, over
/// the scenes, and one event drawn.
fn table_one_over_events_and_scenes(d: &Path, run: &dyn Fn(&[&str]) -> Output) {
    let out = run(&["evaluate", "--csv", "rows.csv"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    for want in [
        "Scored by V_comfort",
        "Scored by V_nominal",
        "| human |",
        "| fisac19 |",
        "| ours |",
        "| ours+filter |",
        "| fisac19+filter |",
        "| fisac19 seed 22 |",
        "| fisac19+filter - fisac19 |",
        "| ours - fisac19 |",
        "| ours+filter - ours |",
        "evaluation run 1",
    ] {
        assert!(text.contains(want), "{want}: {text}");
    }
    let rows = std::fs::read_to_string(d.join("rows.csv")).unwrap();
    // The human once; per seed each policy alone once and through the filter once per
    // yardstick.
    assert_eq!(rows.lines().count(), 1 + (1 + (1 + 2 + 1 + 2) * 2) * 10, "{rows}");
    let out = run(&["evaluate", "--export", "1"]);
    assert_eq!(stdout(&out).lines().count(), rows.lines().count());
    // Over scenes: this data's scenes are all single, so Table I over them is Table I over
    // the events, row for row and bit for bit (a scene of one is its event's scenario).
    let out = run(&["evaluate", "--scenes", "--csv", "scene-rows.csv"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("held-out test scenes (0 of several cyclists")
            && stdout(&out).contains("| single (10) | ours+filter |"),
        "{}",
        stdout(&out)
    );
    assert_eq!(std::fs::read_to_string(d.join("scene-rows.csv")).unwrap(), rows);
    let out = run(&["evaluate", "--scenes", "--figure", "scene.png"]);
    assert!(!out.status.success() && stderr(&out).contains("no scene of several cyclists"), "{}", stderr(&out));
    let event: i64 = rows.lines().nth(1).unwrap().split(',').next().unwrap().parse().unwrap();
    std::fs::create_dir(d.join("fig")).unwrap();
    let out = run(&["plot", "event", &event.to_string(), "--out", "fig/event.svg"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let svg = std::fs::read_to_string(d.join("fig/event.svg")).unwrap();
    assert!(svg.contains("cyclist") && svg.contains("human driver") && svg.contains("ours"));
    let out = run(&["plot", "event", "999999"]);
    assert!(!out.status.success() && stderr(&out).contains("no event 999999"), "{}", stderr(&out));
    let out = run(&["evaluate", "--export", "7"]);
    assert!(!out.status.success() && stderr(&out).contains("no evaluation run 7"), "{}", stderr(&out));
}

#[test]
fn precompute_query_and_plot_with_the_quick_profile() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(
        d.join("whatif.toml"),
        "[comfort]\nmap = \"boxes\"\ndiscomfort_boxes = [{ dx = [-8.0, 8.0], dy = [-2.0, 2.0] }]\n[artifacts]\ndir = \"art\"\n",
    )
    .unwrap();
    let base = ["--profile", "quick", "--config", "whatif.toml"];
    let run = |extra: &[&str]| {
        let args: Vec<&str> = base.iter().chain(extra).copied().collect();
        cyclesafe(d, &args)
    };

    assert!(run(&["data", "ensure"]).status.success());
    let out = run(&["precompute"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(
        text.contains("art/value_nominal.npy (written") && text.contains("art/value_comfort.npy (written"),
        "{text}"
    );
    assert!(
        text.contains("art/policy_fisac19_seed21.onnx (trained")
            && text.contains("art/policy_ours_seed22.onnx (trained"),
        "{text}"
    );
    assert!(d.join("art/plots/training_curves.png").exists() && d.join("art/policy_ours_seed21_curve.csv").exists());
    assert!(text.contains("extra unsafe region"), "{text}");
    for f in ["value_nominal.npy", "value_nominal.json", "value_comfort.npy", "value_comfort.json"] {
        assert!(d.join("art").join(f).exists(), "{f}");
    }
    // A second run keeps what is up to date.
    let out = run(&["precompute"]);
    // (Two value functions and two seeds of each policy.)
    assert!(stdout(&out).matches("(up to date;").count() == 6, "{}", stdout(&out));

    table_one_over_events_and_scenes(d, &run);

    let out = run(&["value", "--function", "comfort", "--dx", "12", "--dv", "-3", "--dy", "1.5", "--speed", "10"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(v["inside"], true);
    assert!(v["value"].as_f64().unwrap().is_finite());
    assert!(v["optimal_control"]["accel"].is_number());

    let out = run(&["value", "--dx", "100", "--dv", "0", "--dy", "0", "--speed", "10"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(v["inside"], false);
    assert_eq!(v["rule"], "extrapolated");
    // 100 m ahead at the same speed: safe, and at most g(s) = 99 m.
    let value = v["value"].as_f64().unwrap();
    assert!(value > 30.0 && value <= 99.0, "{v}");

    scene_answers(&run, d, value);

    let out = run(&["plot", "time-to-unsafe", "--dy", "-0.5", "--out", "fig/time.svg"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let svg = std::fs::read_to_string(d.join("fig/time.svg")).unwrap();
    assert!(svg.contains("time to unsafe [s]") && svg.contains("comfort-aware"), "both panels and the scale");
    let out = run(&["plot", "time-to-unsafe", "--dy", "9", "--out", "fig/time.png"]);
    assert!(!out.status.success() && stderr(&out).contains("outside the grid's dy axis"), "{}", stderr(&out));
    let out = run(&["plot", "value-slice", "--dy", "0.5", "--out", "fig/slice.png"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let png = std::fs::read(d.join("fig/slice.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(png.len() > 10_000, "a real picture, not an empty canvas: {} bytes", png.len());
    let out = run(&["plot", "value-slice", "--dy", "0.5", "--out", "fig/slice.svg"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let svg = std::fs::read_to_string(d.join("fig/slice.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("comfort-aware"));
    let out = run(&["plot", "value-slice", "--dy", "9", "--out", "fig/x.png"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("outside the grid"), "{}", stderr(&out));
    let out = run(&["plot", "value-slice", "--out", "fig/x.jpg"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains(".png or .svg"), "{}", stderr(&out));
}

/// `cyclesafe scene`: each cyclist's value as `value` gives it (`alone` for the cyclist at
/// (100, 0, 0) at 10 m/s), the critical one, the smallest; the CSV form; bad scenes refused.
fn scene_answers(run: &impl Fn(&[&str]) -> Output, d: &Path, alone: f64) {
    let value = alone;
    // A scene: each cyclist's value as `value` gives it, the critical one, the smallest.
    let out = run(&[
        "scene",
        "--speed",
        "10",
        "--cyclist",
        "12,-3,1.5",
        "--cyclist=-4,-2,-1",
        "--cyclist",
        "100,0,0",
        "--conflict",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let scene: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    let values: Vec<f64> = scene["results"].as_array().unwrap().iter().map(|r| r["value"].as_f64().unwrap()).collect();
    assert_eq!(values[2], value, "the third cyclist is the one valued alone above");
    let smallest = values.iter().copied().fold(f64::INFINITY, f64::min);
    assert_eq!(scene["value"].as_f64(), Some(smallest));
    assert_eq!(values[scene["critical"].as_u64().unwrap() as usize - 1], smallest);
    assert!(scene["conflict"].is_boolean() && scene["conflict_scope"].as_str().unwrap().contains("no certificate"));
    for (args, says) in [
        (&["scene", "--cyclist", "1,0,0"][..], "speed"),
        (&["scene", "--speed", "10", "--cyclist", "1,0"][..], "three numbers"),
        (
            &["scene", "--speed", "10", "--cyclist", "1,0,0", "--cyclist", "1,0,0"][..],
            "cyclist 2: the same state as cyclist 1",
        ),
        (&["scene", "--speed", "10", "--cyclist", "1,0,5000"][..], "cyclist 1.dy"),
    ] {
        let out = run(args);
        assert!(!out.status.success() && stderr(&out).contains(says), "{args:?}: {}", stderr(&out));
    }
    std::fs::write(
        d.join("scenes.csv"),
        "scene,dx,dv,dy,speed\n1,12,-3,1.5,10\n1,-4,-2,-1,10\n1,100,0,0,10\n2,100,0,0,10\n",
    )
    .unwrap();
    let out = run(&["scene", "--csv", "scenes.csv"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    let rows: Vec<Vec<&str>> = text.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 2, "{text}");
    assert_eq!((rows[0][1], rows[0][3].parse::<f64>().unwrap()), ("3", smallest));
    assert_eq!((rows[1][1], rows[1][3].parse::<f64>().unwrap()), ("1", value));
    std::fs::write(d.join("scenes.csv"), "scene,dx,dv,dy,speed\n1,12,-3,1.5,10\n2,1,0,0,10\n1,5,0,0,10\n").unwrap();
    let out = run(&["scene", "--csv", "scenes.csv"]);
    assert!(!out.status.success() && stderr(&out).contains("line 4: scene 1 appears again"), "{}", stderr(&out));
}

#[test]
fn loading_with_another_configuration_is_refused_with_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let base = ["--profile", "quick", "--set", "artifacts.dir=\"a\"", "--set", "comfort.map=\"none\""];
    let args = |extra: &[&'static str]| -> Vec<&'static str> { base.iter().chain(extra).copied().collect() };
    assert!(cyclesafe(d, &args(&["data", "ensure"])).status.success());
    let out = cyclesafe(d, &args(&["precompute"]));
    assert!(out.status.success(), "{}", stderr(&out));
    let value = ["value", "--dx", "1", "--dv", "0", "--dy", "0", "--speed", "10"];
    let out = cyclesafe(d, &args(&[&["--set", "reachability.speed.horizon=20.0"][..], &value[..]].concat()));
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("reachability.speed.horizon: 15.0 -> 20.0") && err.contains("cyclesafe precompute"), "{err}");
    // The paper game's keys do not concern the game with speed's artifacts.
    let out = cyclesafe(d, &args(&[&["--set", "reachability.paper.horizon=2.0"][..], &value[..]].concat()));
    assert!(out.status.success(), "{}", stderr(&out));
}

#[test]
fn data_commands_generate_import_and_describe() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let base = ["--profile", "quick", "--set", "store.path=\"s/store.sqlite\""];
    let run = |extra: &[&str]| {
        let args: Vec<&str> = base.iter().chain(extra).copied().collect();
        cyclesafe(d, &args)
    };
    let out = run(&["data", "ensure"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("generated 150 encounters") && text.contains("stored as dataset 1"), "{text}");
    let out = run(&["data", "ensure"]);
    assert!(stdout(&out).contains("nothing to generate"), "{}", stdout(&out));
    let out = run(&["data", "stats"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("test 10") && text.contains("duration [s]"), "{text}");
    // Importing the same tables again changes nothing.
    let out = run(&["data", "import-spmd", "s/synthetic-150-seed7"]);
    assert!(stdout(&out).contains("imported before as dataset 1"), "{}", stdout(&out));
    // The real sample rows hold no bicycle: zero events, no error.
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/spmd-sample");
    let out = run(&["data", "import-spmd", sample.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("0 cyclist events found"), "{}", stdout(&out));
    let out = run(&["data", "import-spmd", "nowhere"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("nowhere"), "{}", stderr(&out));
    let out = run(&["data", "stats", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(v["datasets"].as_array().unwrap().len(), 2);
}

#[test]
fn learned_comfort_pipeline_from_an_empty_store() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let base = ["--profile", "quick"];
    let run = |extra: &[&str]| {
        let args: Vec<&str> = base.iter().chain(extra).copied().collect();
        cyclesafe(d, &args)
    };
    // Without events the learned map cannot be trained, and the error says what to do.
    let out = run(&["precompute"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("cyclesafe data ensure"), "{}", stderr(&out));
    assert!(run(&["data", "ensure"]).status.success());
    let out = run(&["precompute"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    for want in [
        "comfort model",
        "(trained;",
        "ROC AUC",
        "knn-distance",
        "isolation-forest",
        "value_comfort.npy (written",
        "startled box on",
        "of the observed states",
        "% dangerous",
        "extra unsafe region",
        "Figure 1's slice",
    ] {
        assert!(text.contains(want), "{want}: {text}");
    }
    let out = run(&["precompute"]);
    let text = stdout(&out);
    assert!(text.contains("comfort_model.onnx (up to date") && text.matches("(up to date;").count() == 7, "{text}");
    let out = run(&["plot", "comfort-errors"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(d.join("artifacts/quick/plots/comfort_errors.png").exists());
    assert!(d.join("artifacts/quick/comfort_model.onnx").exists());
    batch_queries_from_csv(d, &run);
}

/// Parses CSV text into its header and rows.
fn csv_rows(text: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let mut lines = text.lines().map(|l| l.split(',').map(str::to_owned).collect::<Vec<_>>());
    let header = lines.next().expect("a header");
    (header, lines.collect())
}

/// `value`, `classify` and `recommend --csv` on the artifacts of `run`'s configuration.
fn batch_queries_from_csv(d: &Path, run: &dyn Fn(&[&str]) -> Output) {
    // 2 500 states (more than two chunks of 1 024), in a file with the columns shuffled.
    let states: Vec<[f64; 3]> =
        (0..2500).map(|i| [-20.0 + 0.021 * i as f64, -6.0 + 0.005 * i as f64, ((i % 9) as f64 - 4.0) * 0.5]).collect();
    // At 8 m/s the cyclist's speed 8 + dv stays within the game's [0, 15].
    let mut text = String::from("dy,dx,dv,speed\n");
    for s in &states {
        text += &format!("{},{},{},8\n", s[2], s[0], s[1]);
    }
    std::fs::write(d.join("states.csv"), &text).unwrap();
    let out = run(&["value", "--function", "comfort", "--csv", "states.csv"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let (header, rows) = csv_rows(&stdout(&out));
    assert_eq!(header[..8], ["dx", "dv", "dy", "speed", "horizon", "value", "unsafe", "time_to_unsafe"]);
    assert_eq!(rows.len(), states.len(), "one output row per input row");
    let out = run(&["value", "--function", "comfort", "--csv", "states.csv", "--horizon", "1.2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let (_, at_horizon) = csv_rows(&stdout(&out));
    // Each row is what the single query answers for that state (spot checks, and the order),
    // at the full horizon and at 1.2 s.
    let mut times = 0;
    // (State 950 lies within the collision disc: its time to unsafe is 0.)
    for k in [0, 950, 1023, 1024, 1500, 2499] {
        let [dx, dv, dy] = states[k].map(|v| v.to_string());
        for (rows, extra) in [(&rows, &[][..]), (&at_horizon, &["--horizon", "1.2"][..])] {
            let mut args =
                vec!["value", "--function", "comfort", "--dx", &dx, "--dv", &dv, "--dy", &dy, "--speed", "8"];
            args.extend(extra);
            let single = run(&args);
            assert!(single.status.success(), "{}", stderr(&single));
            let v: serde_json::Value = serde_json::from_str(&stdout(&single)).unwrap();
            assert_eq!(rows[k][..3], [dx.clone(), dv.clone(), dy.clone()], "row {k} keeps its state");
            assert_eq!(rows[k][3], "8", "row {k}");
            assert_eq!(rows[k][4].parse::<f64>().unwrap(), v["horizon"].as_f64().unwrap(), "row {k}");
            assert_eq!(rows[k][5].parse::<f64>().unwrap(), v["value"].as_f64().unwrap(), "row {k}");
            assert_eq!(rows[k][6], v["unsafe"].to_string(), "row {k}");
            // The time to unsafe: empty in CSV where JSON says null.
            assert_eq!(rows[k][7].parse::<f64>().ok(), v["time_to_unsafe"].as_f64(), "row {k}: {v}");
            times += usize::from(v["time_to_unsafe"].is_number());
        }
    }
    assert!(times > 0, "some spot-checked state comes within reach");
    // Past the game's cap (the quick profile's 15 s) no horizon is answered.
    let out = run(&["value", "--csv", "states.csv", "--horizon", "15.5"]);
    assert!(!out.status.success() && stderr(&out).contains("--horizon: must be in (0, 15] s"), "{}", stderr(&out));
    let out = run(&["value", "--dx", "1", "--dv", "0", "--dy", "0", "--speed", "10", "--horizon", "0"]);
    assert!(!out.status.success() && stderr(&out).contains("--horizon: must be in (0,"), "{}", stderr(&out));
    // Standard input, and a bad row named by its line (the header is line 1).
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_cyclesafe"))
        .current_dir(d)
        .args(["--profile", "quick", "value", "--csv", "-"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write;
    child.stdin.take().unwrap().write_all(b"dx,dv,dy,speed\n1,2,3,5\n4,5,6,5\n7,oops,9,5\n").unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success());
    assert!(stderr(&out).contains("standard input line 4"), "{}", stderr(&out));
    // Classification: a label per sample, the same for a sample wherever it stands.
    std::fs::write(d.join("samples.csv"), "dx,dv,dy,da\n10,-2,1,0\n3,-8,0.2,-3\n10,-2,1,0\n").unwrap();
    let out = run(&["classify", "--csv", "samples.csv"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let (header, rows) = csv_rows(&stdout(&out));
    assert_eq!(header, ["dx", "dv", "dy", "da", "error", "label"]);
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[0][4..], rows[2][4..]);
    assert!(rows.iter().all(|r| ["target", "outlier"].contains(&r[5].as_str())), "{rows:?}");
    // Recommendations: with the filter, the policy's own choice is the one without it.
    let obs = "dx,dv,dy,speed,lane_left,lane_right,goal_distance\n12,-6,0.4,11,1.7,1.7,60\n3,-6,0.1,11,1.7,1.7,60\n-2,1,1.2,9,1.2,2.2,40\n";
    std::fs::write(d.join("obs.csv"), obs).unwrap();
    let plain = run(&["recommend", "--csv", "obs.csv", "--policy", "ours"]);
    let filtered = run(&["recommend", "--csv", "obs.csv", "--policy", "ours", "--filter"]);
    assert!(plain.status.success() && filtered.status.success(), "{}", stderr(&filtered));
    let ((h, plain), (_, filtered)) = (csv_rows(&stdout(&plain)), csv_rows(&stdout(&filtered)));
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    assert_eq!(plain.len(), 3);
    for (p, f) in plain.iter().zip(&filtered) {
        assert_eq!(p[col("action")], p[col("policy_action")], "without the filter the policy's choice is taken");
        assert_eq!(p[col("action")], f[col("policy_action")]);
        assert_eq!(f[col("filtered")] == "true", f[col("action")] != f[col("policy_action")]);
        assert!(f[col("predicted_value")].parse::<f64>().is_ok());
    }
    bad_batch_inputs_stop_the_run_naming_file_line_column_and_range(d, run);
}

/// The batch commands check every row as the API does (issue: a NaN read as comfortable).
fn bad_batch_inputs_stop_the_run_naming_file_line_column_and_range(d: &Path, run: &dyn Fn(&[&str]) -> Output) {
    let fails = |args: &[&str], csv: &str, says: &[&str]| {
        std::fs::write(d.join("bad.csv"), csv).unwrap();
        let mut all: Vec<&str> = args.to_vec();
        all.extend(["--csv", "bad.csv"]);
        let out = run(&all);
        assert!(!out.status.success(), "{args:?} {csv:?} succeeded: {}", stdout(&out));
        // No partial answer: a run that fails at its header or first rows writes nothing.
        assert_eq!(stdout(&out), "", "{args:?} {csv:?}");
        for s in says {
            assert!(stderr(&out).contains(s), "{args:?} {csv:?}: {s}: {}", stderr(&out));
        }
    };
    // Out of bounds: the line, the column and the allowed range.
    fails(
        &["classify"],
        "dx,dv,dy,da\n10,-2,1,0\n1e30,0,0,0\n",
        &["bad.csv line 3 column dx", "[-1000, 1000]", "1e30"],
    );
    let obs = "dx,dv,dy,speed,lane_left,lane_right,goal_distance";
    fails(&["recommend"], &format!("{obs}\n12,-6,0.4,-3,1.7,1.7,60\n"), &["line 2 column speed", "[0, 100]"]);
    fails(&["recommend"], &format!("{obs}\n12,-6,0.4,1e300,1.7,1.7,60\n"), &["line 2 column speed"]);
    fails(&["value"], "dx,dv,dy\n1,2,nan\n", &["line 2 column dy", "finite"]);
    fails(&["value"], "dx,dv,dy\n1,2,x\n", &["line 2 column dy", "`x` is not a number"]);
    // An empty input, a header without the columns, a header and no row.
    fails(&["value"], "", &["bad.csv is empty", "dx, dv, dy"]);
    fails(&["classify"], "dx,dv,dy\n1,2,3\n", &["lacks the column(s) da"]);
    fails(&["value"], "dx,dv,dy\n", &["no row"]);
    // Headers in any case.
    std::fs::write(d.join("upper.csv"), "DY,Dx,dV,SPEED\n0.5,10,-3,8\n").unwrap();
    let out = run(&["value", "--csv", "upper.csv"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(csv_rows(&stdout(&out)).1[0][..3], ["10", "-3", "0.5"]);
    // Flags too.
    let out = run(&["value", "--dx", "1e308", "--dv", "0", "--dy", "0", "--speed", "10"]);
    assert!(!out.status.success(), "{}", stdout(&out));
    assert!(stderr(&out).contains("--dx: must be a finite number in [-1000, 1000]"), "{}", stderr(&out));
}

#[test]
fn outputs_are_written_as_cp_would() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let base = ["--profile", "quick", "--set", "artifacts.dir=\"art\"", "--set", "comfort.map=\"none\""];
    let run = |extra: &[&str]| {
        let args: Vec<&str> = base.iter().chain(extra).copied().collect();
        cyclesafe(d, &args)
    };
    assert!(run(&["precompute", "--values-only"]).status.success());
    // A missing folder is an error, and nothing is made.
    for args in [
        &["export", "value", "--format", "csv", "--out", "no/such/v.csv"][..],
        &["plot", "value-slice", "--out", "no/such/v.png"][..],
    ] {
        let out = run(args);
        assert!(!out.status.success(), "{args:?}: {}", stdout(&out));
        assert!(stderr(&out).contains("does not exist"), "{args:?}: {}", stderr(&out));
        assert!(!d.join("no").exists());
    }
    // A FIFO is written through (a reader gets the export) and stays a FIFO.
    let fifo = d.join("pipe.csv");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read_to_string(fifo).unwrap())
    };
    let out = run(&["export", "value", "--format", "csv", "--out", "pipe.csv"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = reader.join().unwrap();
    assert!(
        text.starts_with("dx,vc,dy,v,value,time_to_unsafe\n") && text.lines().count() == 1 + 31 * 6 * 9 * 7,
        "{}",
        text.len()
    );
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
    // A link is followed: the picture lands in its target, the link stays.
    std::fs::write(d.join("target.svg"), "old").unwrap();
    std::os::unix::fs::symlink("target.svg", d.join("link.svg")).unwrap();
    let out = run(&["plot", "value-slice", "--dy", "0", "--out", "link.svg"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(std::fs::symlink_metadata(d.join("link.svg")).unwrap().file_type().is_symlink());
    assert!(std::fs::read_to_string(d.join("target.svg")).unwrap().starts_with("<svg"));
    // A device is written through, not replaced (and its error reported).
    let out = run(&["export", "value", "--out", "/dev/null"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(!std::fs::metadata("/dev/null").unwrap().is_file());
    let out = run(&["export", "value", "--format", "csv", "--out", "/dev/full"]);
    assert!(!out.status.success() && stderr(&out).contains("/dev/full"), "{}", stderr(&out));
    assert!(!std::fs::metadata("/dev/full").unwrap().is_file());
}

/// The project's Python (numpy, scipy), made by `scripts/setup.sh`.
fn project_python() -> std::path::PathBuf {
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join(".cache/venv/bin/python");
    assert!(python.exists(), "{} is missing: run `bash scripts/setup.sh` (the test command does)", python.display());
    python
}

#[test]
fn exported_value_functions_load_back_in_numpy_and_scipy() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let base = ["--profile", "quick", "--set", "artifacts.dir=\"art\"", "--set", "comfort.map=\"none\""];
    let run = |extra: &[&str]| {
        let args: Vec<&str> = base.iter().chain(extra).copied().collect();
        cyclesafe(d, &args)
    };
    assert!(run(&["precompute", "--values-only"]).status.success());
    let mut check = Command::new(project_python());
    check.arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_exports.py"));
    check.arg(d.join("art/value_nominal.npy"));
    for format in ["npz", "mat", "csv"] {
        let out = run(&["export", "value", "--function", "nominal", "--format", format]);
        assert!(out.status.success(), "{}", stderr(&out));
        let path = d.join(format!("art/exports/value_nominal.{format}"));
        assert!(stdout(&out).contains(&format!("art/exports/value_nominal.{format}")), "{}", stdout(&out));
        check.arg(format!("--{format}")).arg(&path);
    }
    let out = check.output().unwrap();
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    assert!(stdout(&out).contains("npz, mat, csv"), "{}", stdout(&out));
}
