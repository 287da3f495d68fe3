//! Artifact sets without a restart: a reload swaps in a published set (answers that depend
//! on what changed change, the others do not; every answer names the set that gave it and
//! equals that set's answer exactly, also while the swap happens), a corrupt set is refused
//! while the old one keeps serving, a rollback returns to the first set's answers, and
//! replicas that follow the store converge on the newest set.

use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

mod common;
use common::config;

use axum::http::StatusCode;
use cyclesafe::artifact::storage::ArtifactStorage;
use cyclesafe::config::Config;
use cyclesafe::service::{self, state::AppState};
use cyclesafe::store::Store;
use serde_json::{Value, json};

/// Status, the `x-artifact-set` header and the body.
async fn call(app: &axum::Router, method: &str, uri: &str, body: Option<&str>) -> (StatusCode, String, Value) {
    let a = common::request(app, method, uri, body).await;
    let set = a.headers.get("x-artifact-set").map(|v| v.to_str().unwrap().to_owned()).unwrap_or_default();
    (a.status, set, a.body)
}

/// The questions whose answers are compared across sets: (path, body, depends on the comfort
/// model).
fn questions() -> Vec<(&'static str, String, bool)> {
    let states: Vec<Value> = (0..120)
        .map(|i| json!({"dx": -14.0 + 0.25 * f64::from(i), "dv": -6.0 + 0.1 * f64::from(i % 40), "dy": -1.0 + 0.02 * f64::from(i % 90), "speed": 6.0 + 0.1 * f64::from(i % 80)}))
        .collect();
    let samples: Vec<Value> = (0..40)
        .map(|i| json!({"dx": -10.0 + 0.5 * f64::from(i), "dv": -3.0 + 0.1 * f64::from(i), "dy": 1.5, "da": -0.2}))
        .collect();
    let observation = json!({"dx": 12.0, "dv": -6.0, "dy": 0.4, "speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0});
    vec![
        ("/v1/safety/values", json!({"function": "nominal", "states": states}).to_string(), false),
        ("/v1/safety/values", json!({"function": "comfort", "states": states}).to_string(), true),
        ("/v1/comfort/classify", json!({"samples": samples}).to_string(), true),
        ("/v1/actions/recommend", json!({"policy": "fisac19", "observation": observation}).to_string(), false),
        ("/v1/actions/recommend", json!({"policy": "ours", "observation": observation}).to_string(), true),
    ]
}

/// Every question's answer, all from one set (whose id is returned).
async fn answers(app: &axum::Router) -> (String, Vec<Value>) {
    let mut sets = Vec::new();
    let mut out = Vec::new();
    for (path, body, _) in questions() {
        let (s, set, v) = call(app, "POST", path, Some(&body)).await;
        assert_eq!(s, StatusCode::OK, "{path}: {v}");
        sets.push(set);
        out.push(v);
    }
    sets.dedup();
    assert_eq!(sets.len(), 1, "one set answered: {sets:?}");
    (sets.remove(0), out)
}

fn cli(root: &Path, args: &[&str], overrides: &[String]) {
    let mut all: Vec<String> = vec!["--profile".into(), "quick".into()];
    for o in overrides {
        all.extend(["--set".into(), o.clone()]);
    }
    all.extend(args.iter().map(|s| s.to_string()));
    let out = Command::new(env!("CARGO_BIN_EXE_cyclesafe")).args(&all).current_dir(root).output().unwrap();
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

fn with(config: &Config, extra: &[&str]) -> Config {
    config.with_overrides(extra).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn artifact_sets_switch_refuse_roll_back_and_are_followed() {
    let config = config();
    let live = config.artifacts_dir().to_owned();
    let store = Store::open(&config.store.url).await.unwrap();
    let storage = ArtifactStorage::local();

    // Set A: what precompute published (and what the live folder holds).
    let state = Arc::new(AppState::load(config.clone()).await.unwrap());
    let app = service::router(state.clone());

    stored_runs_are_served(&app, &config, state.current().set.id.as_str()).await;
    let (s, _, listed) = call(&app, "GET", "/v1/artifact-sets", None).await;
    assert_eq!(s, StatusCode::OK, "{listed}");
    let a = listed["serving"].as_str().unwrap().to_owned();
    assert_eq!(listed["sets"][0]["id"], a, "precompute published the set served: {listed}");
    assert_eq!(listed["sets"][0]["produced_by"], "precompute");
    assert_eq!(listed["sets"][0]["serving"], true);
    let (set_a, answers_a) = answers(&app).await;
    assert_eq!(set_a, a, "answers carry the set's id");

    let (other, b) = publish_another_comfort_model(&config, &live, &store, &storage).await;
    assert_ne!(a, b);
    let answers_b = a_reload_during_requests_answers_from_one_set_or_the_other(&app, (&a, &b), &answers_a).await;
    a_corrupt_set_is_refused(&app, &live, &store, &b, &answers_b).await;

    // Rolling back is a reload of A; a restart serves A too (the live folder holds B's
    // files), while no set is published after the switch.
    let (s, _, r) = call(&app, "POST", "/v1/artifacts/reload", Some(&format!(r#"{{"artifact_set": "{a}"}}"#))).await;
    assert_eq!(s, StatusCode::OK, "{r}");
    assert_eq!(answers(&app).await, (a.clone(), answers_a.clone()), "A's answers again");
    let restarted = AppState::load(config.clone()).await.unwrap();
    assert_eq!(restarted.current().set.id, a, "a restart serves the set switched to");
    drop(restarted);

    followers_converge(&config, &live, &store, other.path(), &app, (&a, &b), &answers_b).await;
}

/// A run stored by `cyclesafe evaluate` is served like a job's, named by the set it scored.
async fn stored_runs_are_served(app: &axum::Router, config: &Config, serving: &str) {
    let root = config.artifacts_dir().parent().unwrap().to_owned();
    cli(&root, &["evaluate"], &common::overrides(&root));
    let (s, _, page) = call(app, "GET", "/v1/evaluations", None).await;
    assert_eq!(s, StatusCode::OK, "{page}");
    assert_eq!(page["total"], 1, "{page}");
    let run = &page["runs"][0];
    assert_eq!(run["produced_by"], "cyclesafe evaluate", "{run}");
    assert_eq!(run["artifact_set"], serving, "{run}");
    let (s, _, one) = call(app, "GET", run["href"].as_str().unwrap(), None).await;
    assert_eq!(s, StatusCode::OK, "{one}");
    assert_eq!(one["id"], run["id"]);
    assert!(one["summary"]["markdown"].as_str().unwrap().contains("fisac19"), "{one}");
    assert!(!one["rows"].as_array().unwrap().is_empty());
    assert_eq!(call(app, "GET", "/v1/evaluations/999", None).await.0, StatusCode::NOT_FOUND);
    assert_eq!(call(app, "GET", "/v1/evaluations/x", None).await.0, StatusCode::BAD_REQUEST);
}

/// Set B: the same configuration with a comfort model trained on other events (another
/// generator seed), hence another comfort value function and other `ours` runs; the nominal
/// value function and the fisac19 runs stay A's. Gives the folder it was made in and its id.
async fn publish_another_comfort_model(
    config: &Config,
    live: &Path,
    store: &Store,
    storage: &ArtifactStorage,
) -> (tempfile::TempDir, String) {
    let other = tempfile::tempdir().unwrap();
    let elsewhere = [
        format!("artifacts.dir={:?}", other.path().join("artifacts").display().to_string()),
        format!("store.path={:?}", other.path().join("store.sqlite").display().to_string()),
        "generator.seed=99".to_owned(),
    ];
    cli(other.path(), &["data", "ensure"], &elsewhere);
    cli(other.path(), &["precompute"], &elsewhere);
    for entry in std::fs::read_dir(other.path().join("artifacts")).unwrap() {
        let name = entry.as_ref().unwrap().file_name().to_string_lossy().into_owned();
        if name.starts_with("comfort_model.") || name.starts_with("value_comfort") || name.starts_with("policy_ours_") {
            std::fs::copy(entry.unwrap().path(), live.join(&name)).unwrap();
        }
    }
    let (published, new) = cyclesafe::app::sets::publish(config, storage, store, "test: other events").await.unwrap();
    assert!(new);
    (other, published.id)
}

/// Reload to B while requests go on: every answer names A or B and equals that set's answer
/// exactly; what depends on the comfort model changed, nothing else did. Gives B's answers.
async fn a_reload_during_requests_answers_from_one_set_or_the_other(
    app: &axum::Router,
    (a, b): (&str, &str),
    answers_a: &[Value],
) -> Vec<Value> {
    let questions = questions();
    let swapped = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let hammering = {
        let (app, questions, swapped) = (app.clone(), questions.clone(), swapped.clone());
        tokio::spawn(async move {
            let mut seen = Vec::new();
            // Until half a second after the reload returned, however long it takes.
            let mut until = None;
            while until.is_none_or(|t| Instant::now() < t) {
                if until.is_none() && swapped.load(std::sync::atomic::Ordering::SeqCst) {
                    until = Some(Instant::now() + Duration::from_millis(500));
                }
                for (k, (path, body, _)) in questions.iter().enumerate() {
                    let (s, set, v) = call(&app, "POST", path, Some(body)).await;
                    assert_eq!(s, StatusCode::OK, "{path} during the swap: {v}");
                    seen.push((k, set, v));
                }
            }
            seen
        })
    };
    tokio::time::sleep(Duration::from_millis(300)).await;
    let reload = format!(r#"{{"artifact_set": "{b}"}}"#);
    let (s, _, r) = call(app, "POST", "/v1/artifacts/reload", Some(&reload)).await;
    swapped.store(true, std::sync::atomic::Ordering::SeqCst);
    assert_eq!(s, StatusCode::OK, "{r}");
    assert_eq!((r["artifact_set"].as_str(), r["previous"].as_str(), &r["switched"]), (Some(b), Some(a), &json!(true)));
    let seen = hammering.await.unwrap();
    let (set_b, answers_b) = answers(app).await;
    assert_eq!(set_b, b);
    let (mut from_a, mut from_b) = (0, 0);
    for (k, set, v) in &seen {
        if *set == a {
            from_a += 1;
            assert_eq!(v, &answers_a[*k], "question {k}: an answer from A is A's");
        } else {
            from_b += 1;
            assert_eq!(set, &b, "question {k}: answered by A or B");
            assert_eq!(v, &answers_b[*k], "question {k}: an answer from B is B's");
        }
    }
    assert!(from_a > 0 && from_b > 0, "the swap happened during the requests ({from_a} from A, {from_b} from B)");
    // What depends on the comfort model changed; nothing else did.
    for (k, (path, _, depends)) in questions.iter().enumerate() {
        if *depends {
            assert_ne!(answers_a[k], answers_b[k], "{path} depends on the comfort model");
        } else {
            assert_eq!(answers_a[k], answers_b[k], "{path} does not depend on the comfort model");
        }
    }
    let (_, _, artifacts) = call(app, "GET", "/v1/artifacts", None).await;
    assert_eq!(artifacts["artifact_set"], b);
    let (_, _, metrics) = call(app, "GET", "/metrics", None).await;
    let metrics = metrics.as_str().unwrap();
    assert!(metrics.contains(&format!("cyclesafe_artifact_set_info{{set=\"{b}\"}} 1")), "{metrics}");
    assert!(metrics.contains("cyclesafe_artifact_reloads_total{outcome=\"switched\"} 1"), "{metrics}");

    answers_b
}

/// A corrupt set is refused, and B keeps serving; unknown and malformed ids are refused too.
async fn a_corrupt_set_is_refused(app: &axum::Router, live: &Path, store: &Store, b: &str, answers_b: &[Value]) {
    let c = "c".repeat(64);
    let frozen_b = live.join("sets").join(b);
    let frozen_c = live.join("sets").join(&c);
    std::fs::create_dir_all(&frozen_c).unwrap();
    for entry in std::fs::read_dir(&frozen_b).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), frozen_c.join(entry.file_name())).unwrap();
    }
    let onnx = frozen_c.join("comfort_model.onnx");
    let mut bytes = std::fs::read(&onnx).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0xff;
    std::fs::write(&onnx, bytes).unwrap();
    cyclesafe::store::artifact_sets::publish(store, &c, &[("comfort_model".into(), "x".into())], "test: corrupt")
        .await
        .unwrap();
    let (s, _, r) = call(app, "POST", "/v1/artifacts/reload", Some(&format!(r#"{{"artifact_set": "{c}"}}"#))).await;
    assert_eq!(s, StatusCode::CONFLICT, "{r}");
    let detail = r["detail"].as_str().unwrap();
    assert!(detail.contains("refused") && detail.contains(b) && detail.contains("comfort"), "{detail}");
    assert_eq!(answers(app).await, (b.to_owned(), answers_b.to_vec()), "B keeps serving");
    let (s, _, r) =
        call(app, "POST", "/v1/artifacts/reload", Some(&format!(r#"{{"artifact_set": "{}"}}"#, "d".repeat(64)))).await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{r}");
    let (s, _, r) = call(app, "POST", "/v1/artifacts/reload", Some(r#"{"artifact_set": "../x"}"#)).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{r}");
}

/// Two replicas that follow the store, each with its own cache of an artifact store: they
/// meet the corrupt set once, converge on each newly published set, and `app` (which does
/// not follow) keeps serving `a`; a restart of the live folder's process serves the newest.
async fn followers_converge(
    config: &Config,
    live: &Path,
    store: &Store,
    other: &Path,
    app: &axum::Router,
    (a, b): (&str, &str),
    answers_b: &[Value],
) {
    let questions = questions();
    // Two replicas that follow the store, each with its own cache of an artifact store
    // (`file://`, the object-store code path), converge on each newly published set: the
    // live folder (B's files) with the fisac19 runs of the other events too, published now.
    let shared = tempfile::tempdir().unwrap();
    let url = format!("file://{}", shared.path().display());
    let shared_storage = ArtifactStorage::open(Some(&url)).unwrap();
    shared_storage.push(live, Path::new("")).await.unwrap();
    let caches = tempfile::tempdir().unwrap();
    let (stop, stopped) = tokio::sync::watch::channel(false);
    let mut replicas = Vec::new();
    for k in 0..2 {
        let cache = caches.path().join(format!("cache-{k}")).display().to_string();
        let following = with(
            config,
            &[
                "service.follow_artifacts=true",
                "service.follow_interval_s=0.2",
                "service.job_kinds=[]",
                &format!("artifacts.url={url:?}"),
                &format!("artifacts.dir={cache:?}"),
            ],
        );
        let state = Arc::new(AppState::load(following).await.unwrap());
        let background = service::start_background(state.clone(), "127.0.0.1:0", stopped.clone());
        replicas.push((service::router(state), background));
    }
    // Each first meets the newest set at its first look: the corrupt one (not even in the
    // artifact store), refused once.
    let refused = "cyclesafe_artifact_reloads_total{outcome=\"refused\"} 1";
    let deadline = Instant::now() + Duration::from_secs(30);
    for (app, _) in &replicas {
        while !call(app, "GET", "/metrics", None).await.2.as_str().unwrap().contains(refused) {
            assert!(Instant::now() < deadline, "a follower never tried the corrupt set");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        assert_eq!(answers(app).await, (b.to_owned(), answers_b.to_vec()), "it serves what it started with");
    }
    for entry in std::fs::read_dir(other.join("artifacts")).unwrap() {
        let name = entry.as_ref().unwrap().file_name().to_string_lossy().into_owned();
        if name.starts_with("policy_fisac19_") {
            std::fs::copy(entry.unwrap().path(), live.join(&name)).unwrap();
        }
    }
    let (newest, new) = cyclesafe::app::sets::publish(config, &shared_storage, store, "test: newest").await.unwrap();
    assert!(new);
    // Published since the switch to A: a restart serves the live folder, which makes it.
    let restarted = AppState::load(config.clone()).await.unwrap();
    assert_eq!(restarted.current().set.id, newest.id, "a newer set than the one switched to: the live folder");
    drop(restarted);
    let deadline = Instant::now() + Duration::from_secs(60);
    for (app, _) in &replicas {
        loop {
            let (_, set, _) = call(app, "POST", "/v1/safety/values", Some(&questions[0].1)).await;
            if set == newest.id {
                break;
            }
            assert!(Instant::now() < deadline, "a follower still serves {set}, not {}", newest.id);
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    for (app, _) in &replicas {
        let (_, _, ready) = call(app, "GET", "/readyz", None).await;
        assert_eq!(ready, json!(format!("ready; serving artifact set {}", &newest.id[..12])));
        let (_, _, r) = call(app, "GET", "/metrics", None).await;
        assert!(r.as_str().unwrap().contains(refused), "the corrupt set was tried once: {r}");
    }
    // A replica that does not follow keeps the set it was given.
    assert_eq!(answers(app).await.0, a);
    let _ = stop.send(true);
    for (_, background) in replicas {
        background.await.unwrap();
    }
}

/// `POST path` with a JSON body and `Host: localhost`: the raw answer.
fn post(port: u16, path: &str, body: &str) -> String {
    common::http(
        port,
        &format!(
            "POST {path} HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\
             Connection: close\r\n\r\n{body}",
            body.len()
        ),
    )
}

/// The status of a raw answer.
fn status(answer: &str) -> u16 {
    answer.split(' ').nth(1).and_then(|s| s.parse().ok()).unwrap_or_else(|| panic!("no status: {answer}"))
}

/// The value of header `name` (lowercase) of a raw answer.
fn header<'a>(answer: &'a str, name: &str) -> Option<&'a str> {
    let head = answer.split("\r\n\r\n").next()?;
    head.lines().find_map(|l| l.split_once(':').filter(|(k, _)| k.eq_ignore_ascii_case(name)).map(|(_, v)| v.trim()))
}

/// The JSON body of a raw answer.
fn body(answer: &str) -> Value {
    let text = answer.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    serde_json::from_str(text).unwrap_or_else(|_| Value::String(text.to_owned()))
}

/// A server started with the nominal value function alone (`precompute --nominal-only`)
/// serves it; what needs the rest answers 503 with `Retry-After`, naming the missing part and
/// the jobs that make it; `/readyz` is ready and lists what is missing (not ready with
/// `service.ready_when = "complete"`), and `/v1/artifact-sets` says the same. `precompute
/// --jobs` makes the rest with the first server's jobs, both servers switch to the complete
/// set without a restart, and that set is, bit for bit, the one `precompute` makes
/// in-process (the fixture's).
#[test]
fn a_server_starts_with_the_nominal_value_and_switches_to_the_complete_set() {
    let full = cyclesafe::app::Artifacts::load(&config(), None).unwrap().set().id;
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let mut settings = common::overrides(root);
    cli(root, &["data", "ensure"], &settings);
    cli(root, &["precompute", "--nominal-only"], &settings);
    settings.push("service.follow_interval_s=0.2".into());
    let runs_jobs = [&settings[..], &["service.job_slots=2".to_owned()]].concat();
    let (_a, a) = common::spawn_server(&runs_jobs, root);
    let waits =
        [&settings[..], &["service.ready_when=\"complete\"".to_owned(), "service.job_kinds=[]".to_owned()]].concat();
    let (_b, b) = common::spawn_server(&waits, root);

    let ready = common::get(a, "/readyz");
    assert_eq!(status(&ready), 200, "{ready}");
    assert!(ready.contains("lacks 6 part(s)") && ready.contains("comfort_model (not computed yet)"), "{ready}");
    assert!(ready.contains("nothing is computing them"), "{ready}");
    let not_ready = common::get(b, "/readyz");
    assert_eq!(status(&not_ready), 503, "{not_ready}");
    assert_eq!(header(&not_ready, "retry-after"), Some("10"), "{not_ready}");
    let sets = body(&common::get(a, "/v1/artifact-sets"));
    assert_eq!(sets["complete"], false, "{sets}");
    let missing: Vec<&str> = sets["missing"].as_array().unwrap().iter().map(|m| m["name"].as_str().unwrap()).collect();
    let expected = ["comfort_model", "value_comfort", "policy_fisac19_seed21", "policy_fisac19_seed22"];
    assert_eq!(&missing[..4], &expected, "{sets}");
    assert_eq!(&missing[4..], &["policy_ours_seed21", "policy_ours_seed22"], "{sets}");

    // The nominal value is answered; each question that needs a missing part is a 503.
    let value = |function: &str| {
        format!(r#"{{"function": "{function}", "state": {{"dx": 5, "dv": 0, "dy": 1, "speed": 10}}}}"#)
    };
    let nominal = post(a, "/v1/safety/value", &value("nominal"));
    assert_eq!(status(&nominal), 200, "{nominal}");
    assert!(body(&nominal)["value"].is_f64(), "{nominal}");
    let observation =
        r#"{"dx": 12, "dv": -6, "dy": 0.4, "speed": 11, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60}"#;
    let sample = r#"{"samples": [{"dx": -4, "dv": 1, "dy": 1.5, "da": 0}]}"#;
    for (path, request, part) in [
        ("/v1/safety/value", value("comfort"), "the comfort value function"),
        (
            "/v1/actions/recommend",
            format!(r#"{{"policy": "fisac19", "observation": {observation}}}"#),
            "the fisac19 policy",
        ),
        (
            "/v1/actions/recommend",
            format!(r#"{{"policy": "ours", "seed": 22, "observation": {observation}}}"#),
            "the ours policy (seed 22)",
        ),
        ("/v1/comfort/classify", sample.to_owned(), "the comfort model"),
        (
            "/v1/scenes/value",
            r#"{"function": "comfort", "speed": 10, "cyclists": [{"dx": 5, "dv": 0, "dy": 1}]}"#.to_owned(),
            "the comfort value function",
        ),
        ("/v1/jobs", r#"{"kind": "evaluate"}"#.to_owned(), "an evaluation of the served set"),
    ] {
        let answer = post(a, path, &request);
        assert_eq!(status(&answer), 503, "{path}: {answer}");
        assert_eq!(header(&answer, "retry-after"), Some("10"), "{path}: {answer}");
        let detail = body(&answer)["detail"].as_str().unwrap().to_owned();
        assert!(
            detail.starts_with(&format!("{part} is not served yet")) && detail.contains("lacks 6 part(s)"),
            "{detail}"
        );
    }

    for (path, part) in [
        ("/v1/value-functions/comfort", "the comfort value function"),
        ("/v1/pictures/value-slice", "the comfort value function's panel"),
    ] {
        let answer = common::get(a, path);
        assert_eq!((status(&answer), header(&answer, "retry-after")), (503, Some("10")), "{path}: {answer}");
        assert!(body(&answer)["detail"].as_str().unwrap().starts_with(part), "{answer}");
    }
    let index = body(&common::get(a, "/v1/value-functions"));
    assert_eq!((index["value_functions"].as_array().unwrap().len(), &index["missing"]), (1, &json!(["comfort"])));

    // The rest, as jobs the first server runs; both switch once the sweep publishes the set.
    cli(root, &["precompute", "--jobs"], &settings);
    let deadline = Instant::now() + Duration::from_secs(60);
    for port in [a, b] {
        loop {
            let ready = common::get(port, "/readyz");
            if status(&ready) == 200 && ready.contains("ready; serving artifact set") {
                assert!(ready.contains(&full[..12]), "the complete set is the in-process precompute's {full}: {ready}");
                break;
            }
            assert!(Instant::now() < deadline, "no switch to the complete set: {ready}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    let answer = post(a, "/v1/actions/recommend", &format!(r#"{{"policy": "ours", "observation": {observation}}}"#));
    assert_eq!(status(&answer), 200, "{answer}");
    assert_eq!(header(&answer, "x-artifact-set"), Some(full.as_str()), "{answer}");
    let sets = body(&common::get(b, "/v1/artifact-sets"));
    assert!(sets["complete"] == true && sets["missing"] == json!([]) && sets["serving"] == full.as_str(), "{sets}");
}

/// What a partial folder serves is checked as a complete one is: a complete folder lacks
/// nothing and makes the set `Artifacts::load` makes; a deleted run is missing alone; a
/// corrupt comfort model is missing, and so is everything made from it (the comfort-aware
/// value function, then the ours runs), each saying why; without the nominal value function
/// nothing is served, and the error says how to make it.
#[test]
fn a_partial_folder_serves_only_what_passes_its_checks() {
    let fixture = config();
    let dir = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(fixture.artifacts_dir()).unwrap() {
        let path = entry.unwrap().path();
        if path.is_file() {
            std::fs::copy(&path, dir.path().join(path.file_name().unwrap())).unwrap();
        }
    }
    let copy = with(&fixture, &[&format!("artifacts.dir={:?}", dir.path().display().to_string())]);
    let available = || cyclesafe::app::Artifacts::load_available(&copy);
    let names = |missing: &[cyclesafe::app::MissingPart]| missing.iter().map(|m| m.name.clone()).collect::<Vec<_>>();
    let (whole, missing) = available().unwrap();
    assert!(missing.is_empty(), "{missing:?}");
    assert_eq!(whole.set(), cyclesafe::app::Artifacts::load(&fixture, None).unwrap().set());

    std::fs::remove_file(dir.path().join("policy_fisac19_seed22.onnx")).unwrap();
    let (_, missing) = available().unwrap();
    assert_eq!(names(&missing), ["policy_fisac19_seed22"]);

    let model = dir.path().join("comfort_model.onnx");
    let mut bytes = std::fs::read(&model).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&model, bytes).unwrap();
    let (partial, missing) = available().unwrap();
    assert_eq!(
        names(&missing),
        ["comfort_model", "value_comfort", "policy_fisac19_seed22", "policy_ours_seed21", "policy_ours_seed22"]
    );
    assert!(missing[0].why.contains("corrupt") || missing[0].why.contains("sha256"), "{missing:?}");
    assert!(missing[1].why.contains("without the comfort model"), "{missing:?}");
    assert_eq!(missing[3].why, "it needs the comfort value function", "{missing:?}");
    assert!(partial.comfort_model.is_none() && partial.values.comfort.is_none());
    assert_eq!(partial.policies.len(), 1, "fisac19 seed 21 alone");

    std::fs::remove_file(dir.path().join("value_nominal.npy")).unwrap();
    let e = format!("{:#}", available().err().expect("no nominal value function, no server"));
    assert!(e.contains("precompute --nominal-only"), "{e}");
}
