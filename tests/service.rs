//! The HTTP service: handlers in process (tower `oneshot`) and a real server on 127.0.0.1
//! port 0, with quick-profile artifacts computed in a temporary directory.

use std::path::Path;
use std::process::Command;
use std::sync::Arc;

mod common;
use common::{config, fixture, get, http, overrides, spawn_server, spawn_server_with, stop};

use axum::body::Body;
use axum::http::{Request, StatusCode};
use cyclesafe::app::jobs::JobSpec;
use cyclesafe::config::Config;
use cyclesafe::jobs::JobState;
use cyclesafe::service::{self, state::AppState};
use serde_json::{Value, json};
use tower::ServiceExt;

/// Claims jobs as a replica that died would have.
const TEST_CLAIMANT: cyclesafe::jobs::Claimant<'static> = cyclesafe::jobs::Claimant {
    replica: "dead-replica",
    artifact_set: "none",
    lease_s: 600.0,
    kinds: cyclesafe::app::jobs::KIND_NAMES,
    known: cyclesafe::app::jobs::KIND_NAMES,
};

/// Held by each test that starts a job runner on the tests' shared store.
static ONE_RUNNER: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

async fn app() -> axum::Router {
    let state = AppState::load(config()).await.expect("artifacts load");
    service::router(Arc::new(state))
}

async fn call(app: &axum::Router, method: &str, uri: &str, body: Option<&str>) -> (StatusCode, Value) {
    let a = common::request(app, method, uri, body).await;
    (a.status, a.body)
}

#[tokio::test]
async fn safety_values_single_batch_and_outside() {
    let app = app().await;
    let (s, v) =
        call(&app, "POST", "/v1/safety/value", Some(r#"{"state": {"dx": 12, "dv": -3, "dy": 1.5, "speed": 10}}"#))
            .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["inside"], true);
    assert!(v["value"].as_f64().unwrap().is_finite() && v["unsafe"].is_boolean());
    // The game with speed: its gradient over (dx, vc, dy, v), its control with the yaw.
    assert!(v["optimal_control"]["accel"].is_number() && v["gradient"]["vc"].is_number(), "{v}");
    assert!(v["gradient"]["v"].is_number() && v["gradient"].get("dv").is_none(), "{v}");
    let yaw = v["optimal_control"]["yaw"].as_f64().unwrap();
    let lateral = v["optimal_control"]["lateral_velocity"].as_f64().unwrap();
    assert!(yaw.abs() <= 0.1 + 1e-12 && (lateral - 10.0 * yaw.sin()).abs() < 1e-9, "{v}");
    let (s, v) = call(
        &app,
        "POST",
        "/v1/safety/value",
        Some(r#"{"function": "comfort", "state": {"dx": 0.2, "dv": -5, "dy": 0, "speed": 8}}"#),
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["unsafe"], true);
    // Without the speed, or beyond the vehicle's, the answer names the field.
    for (body, detail) in [
        (r#"{"state": {"dx": 12, "dv": -3, "dy": 1.5}}"#, "give the speed"),
        (r#"{"state": {"dx": 12, "dv": -3, "dy": 1.5, "speed": 31}}"#, "outside [0, 30]"),
    ] {
        let (s, v) = call(&app, "POST", "/v1/safety/value", Some(body)).await;
        assert_eq!((s, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("state.speed")), "{v}");
        assert!(v["detail"].as_str().unwrap().contains(detail), "{v}");
    }
    // Off the grid: the value function's one rule, saying so.
    let c = config();
    let (vf, _) =
        cyclesafe::artifact::load_value_function(c.artifacts_dir(), cyclesafe::reach::ValueFunctionName::Nominal, &c)
            .unwrap();
    for state in [[100.0, 0.0, 0.0], [6.0, -30.0, 0.3], [-2.0, 3.0, -7.5]] {
        let body = json!({"state": {"dx": state[0], "dv": state[1], "dy": state[2], "speed": 10.0}}).to_string();
        let (s, v) = call(&app, "POST", "/v1/safety/value", Some(&body)).await;
        assert_eq!((s, &v["inside"], &v["rule"]), (StatusCode::OK, &json!(false), &json!("extrapolated")), "{v}");
        let want = vf.at(&cyclesafe::reach::Encounter::with_speed(state, 10.0)).unwrap();
        // (serde_json's default float parsing is within an ulp or two.)
        assert!((v["value"].as_f64().unwrap() - want.value).abs() < 1e-9, "{state:?}: {v} vs {want:?}");
        assert!((-1.0..=state[0].hypot(state[2]) - 1.0).contains(&want.value));
    }
    let batch = json!({"states": (0..1000).map(|i| json!({"dx": -15.0 + 0.05 * i as f64, "dv": -2.0, "dy": 0.5, "speed": 9.0})).collect::<Vec<_>>()});
    let (s, v) = call(&app, "POST", "/v1/safety/values", Some(&batch.to_string())).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["results"].as_array().unwrap().len(), 1000);
}

#[tokio::test]
async fn bad_requests_get_a_json_error_naming_the_problem() {
    let app = app().await;
    for (body, status, code) in [
        ("{not json", StatusCode::BAD_REQUEST, "malformed_json"),
        (r#"{"state": {"dx": "ten", "dv": 0, "dy": 0}}"#, StatusCode::UNPROCESSABLE_ENTITY, "invalid_body"),
        (r#"{"state": {"dx": NaN, "dv": 0, "dy": 0}}"#, StatusCode::BAD_REQUEST, "malformed_json"),
        (r#"{"state": {"dx": 1e999, "dv": 0, "dy": 0}}"#, StatusCode::BAD_REQUEST, "malformed_json"),
        (r#"{"state": {"dx": 1, "dv": 0}}"#, StatusCode::UNPROCESSABLE_ENTITY, "invalid_body"),
        (
            r#"{"function": "optimistic", "state": {"dx": 1, "dv": 0, "dy": 0}}"#,
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_body",
        ),
        (r#"{"state": {"dx": 1, "dv": 0, "dy": 0}, "extra": 1}"#, StatusCode::UNPROCESSABLE_ENTITY, "invalid_body"),
        // An array where the state object belongs.
        (r#"{"state": [10, -3, 1.5]}"#, StatusCode::UNPROCESSABLE_ENTITY, "invalid_body"),
        // Finite but beyond the documented bounds.
        (r#"{"state": {"dx": 1e300, "dv": 0, "dy": 0}}"#, StatusCode::UNPROCESSABLE_ENTITY, "invalid_field"),
    ] {
        let (s, v) = call(&app, "POST", "/v1/safety/value", Some(body)).await;
        assert_eq!(s, status, "{body}: {v}");
        assert_eq!(v["code"], code, "{body}: {v}");
        assert!(!v["detail"].as_str().unwrap().is_empty());
        // RFC 9457 problems.
        assert_eq!(
            (v["type"].as_str(), v["status"].as_u64()),
            (Some("about:blank"), Some(u64::from(s.as_u16()))),
            "{v}"
        );
    }
    let (s, v) = call(&app, "POST", "/v1/safety/values", Some(r#"{"states": []}"#)).await;
    assert_eq!((s, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("states")));
    let many = json!({"states": vec![json!({"dx": 1, "dv": 0, "dy": 0}); 10001]});
    let (s, v) = call(&app, "POST", "/v1/safety/values", Some(&many.to_string())).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("at most 10000"));
    let huge = format!(
        r#"{{"states": [{}]}}"#,
        vec![r#"{"dx": 1.00000000, "dv": 0.0000000, "dy": 0.00000000}"#; 90000].join(",")
    );
    let (s, v) = call(&app, "POST", "/v1/safety/values", Some(&huge)).await;
    assert_eq!(s, StatusCode::PAYLOAD_TOO_LARGE, "{v}");
    assert_eq!(v["code"], "payload_too_large");
    let (s, v) = call(&app, "GET", "/v1/nothing", None).await;
    assert_eq!((s, v["code"].as_str()), (StatusCode::NOT_FOUND, Some("not_found")));
}

#[tokio::test]
async fn comfort_classification() {
    let app = app().await;
    let body =
        r#"{"samples": [{"dx": 12, "dv": -3, "dy": 1.5, "da": -0.2}, {"dx": -19, "dv": 9.5, "dy": 3.9, "da": -1.9}]}"#;
    let (s, v) = call(&app, "POST", "/v1/comfort/classify", Some(body)).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let r = v["results"].as_array().unwrap();
    assert_eq!(r.len(), 2);
    for x in r {
        let (e, t) = (x["error"].as_f64().unwrap(), x["threshold"].as_f64().unwrap());
        assert_eq!(x["label"], if e > t { "outlier" } else { "target" });
    }
    assert_eq!(r[1]["label"], "outlier");
    let (s, v) = call(&app, "POST", "/v1/comfort/classify", Some(r#"{"samples": []}"#)).await;
    assert_eq!((s, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("samples")));
}

#[tokio::test]
async fn events_artifacts_health_and_metrics() {
    let app = app().await;
    let (s, v) = call(&app, "GET", "/v1/events?limit=5&offset=2", None).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["events"].as_array().unwrap().len(), 5);
    assert_eq!(v["total"], 150);
    let (_, v) = call(&app, "GET", "/v1/events?split=test&limit=500", None).await;
    assert_eq!(v["total"], 10);
    let id = v["events"][0]["id"].as_i64().unwrap();
    let (s, v) = call(&app, "GET", &format!("/v1/events/{id}"), None).await;
    assert_eq!(s, StatusCode::OK);
    assert!(!v["samples"].as_array().unwrap().is_empty());
    // Its scene, whole: the quick profile's encounters are scenes of one.
    assert_eq!((v["scene"]["kind"].as_str(), v["scene"]["cyclists"].as_i64()), (Some("single"), Some(1)), "{v}");
    assert_eq!(v["scene"]["events"], serde_json::json!([id]));
    assert_eq!(v["event"]["scene_id"], v["scene"]["id"]);
    assert_eq!(call(&app, "GET", "/v1/events/999999", None).await.0, StatusCode::NOT_FOUND);
    assert_eq!(call(&app, "GET", "/v1/events/abc", None).await.0, StatusCode::BAD_REQUEST);
    assert_eq!(call(&app, "GET", "/v1/events?limit=0", None).await.0, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(call(&app, "GET", "/v1/events?split=holdout", None).await.0, StatusCode::BAD_REQUEST);
    let (s, v) = call(&app, "GET", "/v1/artifacts", None).await;
    assert_eq!(s, StatusCode::OK);
    let names: Vec<&str> = v["artifacts"].as_array().unwrap().iter().map(|a| a["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "value_nominal",
            "value_comfort",
            "comfort_model",
            "policy_fisac19_seed21",
            "policy_fisac19_seed22",
            "policy_ours_seed21",
            "policy_ours_seed22"
        ]
    );
    assert_eq!(call(&app, "GET", "/healthz", None).await.0, StatusCode::OK);
    assert_eq!(call(&app, "GET", "/readyz", None).await.0, StatusCode::OK);
    let (s, v) = call(&app, "GET", "/metrics", None).await;
    assert_eq!(s, StatusCode::OK);
    let text = v.as_str().unwrap();
    assert!(text.contains("cyclesafe_http_requests_total") && text.contains("route=\"/v1/events/{id}\""), "{text}");
    let (s, v) = call(&app, "GET", "/docs/", None).await;
    assert_eq!(s, StatusCode::OK);
    assert!(v.as_str().unwrap().contains("swagger"), "interactive docs are served from the binary");
}

#[tokio::test]
async fn value_slice_pictures() {
    let app = app().await;
    let req = Request::builder().uri("/v1/pictures/value-slice?dy=0.5").body(Body::empty()).unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    assert_eq!(resp.headers()["content-type"], "image/png");
    let png = axum::body::to_bytes(resp.into_body(), usize::MAX).await.unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let (s, v) = call(&app, "GET", "/v1/pictures/value-slice?dy=0.5&format=svg", None).await;
    assert_eq!(s, StatusCode::OK);
    assert!(v.as_str().unwrap().contains("<svg"));
    let (s, v) = call(&app, "GET", "/v1/pictures/value-slice?dy=9", None).await;
    assert_eq!((s, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("dy")));
    let (s, v) = call(&app, "GET", "/v1/pictures/value-slice?dy=0.5&speed=12&format=svg", None).await;
    assert_eq!(s, StatusCode::OK);
    assert!(v.as_str().unwrap().contains("v = 12 m/s"), "the slice's speed is in its caption");
    let (s, v) = call(&app, "GET", "/v1/pictures/value-slice?speed=40", None).await;
    assert_eq!((s, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("speed")), "{v}");
    let (s, v) = call(&app, "GET", "/v1/pictures/time-to-unsafe?speed=-1", None).await;
    assert_eq!((s, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("speed")), "{v}");
    assert_eq!(call(&app, "GET", "/v1/pictures/value-slice?format=gif", None).await.0, StatusCode::BAD_REQUEST);
}

#[tokio::test]
async fn checked_in_openapi_matches_what_is_served() {
    use cyclesafe::service::openapi::{Limits, document, for_config};
    let config = config();
    let (s, served) = call(&app().await, "GET", "/openapi.json", None).await;
    assert_eq!(s, StatusCode::OK);
    // A server's document states its configuration's limits: here the quick profile's.
    assert_eq!(served, for_config(&config));
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi/openapi.json");
    let checked_in: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(
        checked_in,
        for_config(&Config::defaults()),
        "openapi/openapi.json is stale: regenerate it with `cargo run --release -- openapi > openapi/openapi.json`"
    );
    // The limits as the configurations set them: the game with speed's cap of 30 s by
    // default, 15 s in the quick profile; the speed required within [0, 30] m/s.
    assert_eq!(
        Limits::of(&Config::defaults()),
        Limits { horizon: 30.0, max_speed: Some(30.0), dy: [-6.0, 6.0], scene_cyclists: 64, batch_scenes: 156 }
    );
    assert_eq!(
        Limits::of(&config),
        Limits { horizon: 15.0, max_speed: Some(30.0), dy: [-4.0, 4.0], scene_cyclists: 64, batch_scenes: 156 }
    );
    let state = &served["components"]["schemas"]["RelativeState"];
    assert!(state["required"].as_array().unwrap().contains(&"speed".into()), "{state}");
    assert_eq!(served["components"]["schemas"]["ValueRequest"]["properties"]["horizon"]["maximum"], 15.0);
    assert_ne!(document(), checked_in, "the shared document has no limits");
}

#[test]
fn real_server_on_port_0_answers_and_shuts_down_on_sigterm() {
    let root = &fixture().root;
    let (child, port) = spawn_server(&overrides(root), root);
    let health = get(port, "/healthz");
    assert!(health.starts_with("HTTP/1.1 200") && health.contains("x-request-id"), "{health}");
    let body = r#"{"state": {"dx": 12, "dv": -3, "dy": 1.5, "speed": 10}}"#;
    let req = format!(
        "POST /v1/safety/value HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    let resp = http(port, &req);
    assert!(resp.starts_with("HTTP/1.1 200") && resp.contains("\"inside\":true"), "{resp}");
    stop(child);
}

#[test]
fn sigterm_the_moment_the_server_says_listening_still_shuts_down_gracefully() {
    // An orchestrator may stop a replica as soon as it is up; the signal handlers must be in
    // place by then, or SIGTERM's default action kills the process (exit by signal, not 0).
    let root = &fixture().root;
    for _ in 0..5 {
        let (child, _port) = spawn_server(&overrides(root), root);
        stop(child);
    }
}

#[test]
fn an_interrupted_evaluation_job_runs_after_a_real_restart_and_its_result_survives_the_next() {
    // A store of its own, with the quick profile's events.
    let dir = tempfile::tempdir().unwrap();
    let mut o = overrides(&fixture().root);
    o[1] = format!("store.path={:?}", dir.path().join("s.sqlite").display().to_string());
    let mut args: Vec<String> = vec!["--profile".into(), "quick".into()];
    for x in &o {
        args.extend(["--set".into(), x.clone()]);
    }
    args.extend(["data".into(), "ensure".into()]);
    let out = Command::new(env!("CARGO_BIN_EXE_cyclesafe")).args(&args).current_dir(dir.path()).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // What a killed server leaves behind: an evaluation job marked processing.
    let id = tokio::runtime::Runtime::new().unwrap().block_on(async {
        let store = cyclesafe::store::Store::open(&cyclesafe::store::StoreUrl::Sqlite(dir.path().join("s.sqlite")))
            .await
            .unwrap();
        let id =
            common::enqueue(&store, &JobSpec::from(cyclesafe::app::jobs::evaluate::Evaluate::default()), None).await;
        let claimed = cyclesafe::store::jobs::claim_next(&store, TEST_CLAIMANT).await.unwrap().unwrap();
        assert_eq!(claimed.state, JobState::Processing);
        store.close().await;
        id
    });
    let (child, port) = spawn_server(&o, dir.path());
    let mut status = String::new();
    for _ in 0..300 {
        status = get(port, &format!("/v1/jobs/{id}"));
        if status.contains("\"status\":\"succeeded\"") || status.contains("\"status\":\"failed\"") {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    assert!(status.contains("\"status\":\"succeeded\""), "{status}");
    let first = get(port, &format!("/v1/jobs/{id}/results"));
    assert!(first.starts_with("HTTP/1.1 200") && first.contains("ours+filter"), "{first}");
    stop(child);
    // After another restart the finished result is intact.
    let (child, port) = spawn_server(&o, dir.path());
    let again = get(port, &format!("/v1/jobs/{id}/results"));
    let body = |r: &str| r.split("\r\n\r\n").nth(1).map(str::to_owned);
    assert_eq!(body(&again), body(&first));
    stop(child);
}

/// A state over the fixture's artifacts and a fresh, empty store of its own.
async fn state_with_fresh_store() -> (tempfile::TempDir, AppState) {
    let store_dir = tempfile::tempdir().unwrap();
    let mut o = overrides(&fixture().root);
    o[1] = format!("store.path={:?}", store_dir.path().join("s.sqlite").display().to_string());
    let config = Config::load(Some("quick"), None, &o).unwrap();
    (store_dir, AppState::load(config).await.unwrap())
}

async fn call_with(
    app: &axum::Router,
    method: &str,
    uri: &str,
    body: &str,
    token: Option<&str>,
) -> (StatusCode, Value, Option<String>) {
    let mut req = Request::builder().method(method).uri(uri).header("content-type", "application/json");
    if let Some(t) = token {
        req = req.header("authorization", format!("Bearer {t}"));
    }
    let resp = app.clone().oneshot(req.body(Body::from(body.to_owned())).unwrap()).await.unwrap();
    let status = resp.status();
    let location = resp.headers().get("location").map(|v| v.to_str().unwrap().to_owned());
    let bytes = axum::body::to_bytes(resp.into_body(), usize::MAX).await.unwrap();
    (status, serde_json::from_slice(&bytes).unwrap_or(Value::Null), location)
}

async fn wait_for(app: &axum::Router, location: &str) -> Value {
    for _ in 0..300 {
        let (_, v) = call(app, "GET", location, None).await;
        if !["enqueued", "processing"].contains(&v["status"].as_str().unwrap_or("")) {
            return v;
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    panic!("job {location} did not finish in 30 s");
}

#[tokio::test]
async fn import_job_runs_in_the_background_and_reports() {
    let (store_dir, state) = state_with_fresh_store().await;
    let state = Arc::new(state);
    // One job runner at a time on the shared SQLite store: a runner starting up queues
    // again whatever the store shows running (one process per SQLite store runs jobs).
    let _one_runner = ONE_RUNNER.lock().await;
    let runner = service::start_background(state.clone(), "in-process", tokio::sync::watch::channel(false).1);
    let app = service::router(state.clone());
    // Below `imports` beside the store, the default import root.
    let tables = store_dir.path().join("imports/tables");
    cyclesafe::data::synthetic::generate(&tables, &cyclesafe::data::GeneratorConfig::plain(20, 3), |_| {}).unwrap();
    let body = json!({"kind": "import-spmd", "dir": tables}).to_string();
    let (s, v, location) = call_with(&app, "POST", "/v1/jobs", &body, None).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    let location = location.expect("a Location header");
    assert_eq!(location, format!("/v1/jobs/{}", v["id"].as_str().unwrap()));
    let done = wait_for(&app, &location).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["progress"], 1.0);
    assert_eq!(done["result"]["outcome"]["Imported"]["inserted"], 20, "{done}");
    let (_, page) = call(&app, "GET", "/v1/events?limit=1", None).await;
    assert_eq!(page["total"], 20);
    let (s, _, _) = call_with(&app, "POST", &format!("{location}/cancel"), "", None).await;
    assert_eq!(s, StatusCode::CONFLICT);
    let (_, jobs) = call(&app, "GET", "/v1/jobs", None).await;
    assert_eq!(jobs["total"], 1);
    assert_eq!(call(&app, "GET", &format!("/v1/jobs/{}", uuid::Uuid::new_v4()), None).await.0, StatusCode::NOT_FOUND);
    // Not there and not allowed get the same answer: a client learns nothing of the files.
    let outside = tempfile::tempdir().unwrap();
    cyclesafe::data::synthetic::generate(outside.path(), &cyclesafe::data::GeneratorConfig::plain(5, 3), |_| {})
        .unwrap();
    let mut answers = Vec::new();
    for dir in [json!("/no/such/dir"), json!("/etc"), json!("../../"), json!(outside.path())] {
        let body = json!({"kind": "import-spmd", "dir": dir}).to_string();
        let (s, v, _) = call_with(&app, "POST", "/v1/jobs", &body, None).await;
        assert_eq!((s, v["field"].as_str()), (StatusCode::NOT_FOUND, Some("dir")), "{dir}: {v}");
        answers.push(v["detail"].clone());
    }
    assert!(answers.windows(2).all(|w| w[0] == w[1]), "{answers:?}");
    // A table in an allowed directory that links outside is not read.
    let linked = store_dir.path().join("imports/linked");
    std::fs::create_dir(&linked).unwrap();
    for name in ["DataFrontTargets.csv", "DataWsu.csv", "DataLane.csv"] {
        std::os::unix::fs::symlink(outside.path().join(name), linked.join(name)).unwrap();
    }
    let body = json!({"kind": "import-spmd", "dir": linked}).to_string();
    let (s, v, location) = call_with(&app, "POST", "/v1/jobs", &body, None).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    let done = wait_for(&app, &location.unwrap()).await;
    assert_eq!(done["status"], "failed", "{done}");
    assert!(done["message"].as_str().unwrap().contains("outside the import roots"), "{done}");
    let (s, _, _) = call_with(&app, "POST", "/v1/jobs", r#"{"kind": "evaluate-everything"}"#, None).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
    runner.abort();
}

#[tokio::test]
async fn a_job_left_processing_by_a_dead_process_runs_again_after_restart() {
    let (store_dir, state) = state_with_fresh_store().await;
    let tables = store_dir.path().join("imports/tables");
    cyclesafe::data::synthetic::generate(&tables, &cyclesafe::data::GeneratorConfig::plain(12, 4), |_| {}).unwrap();
    // What a crash leaves behind: a job marked processing that nobody runs.
    let spec = JobSpec::from(cyclesafe::app::jobs::import::ImportSpmd { dir: tables.display().to_string() });
    let id = common::enqueue(&state.store, &spec, None).await;
    let claimed = cyclesafe::store::jobs::claim_next(&state.store, TEST_CLAIMANT).await.unwrap().unwrap();
    assert_eq!((claimed.id.as_str(), claimed.state), (id.as_str(), JobState::Processing));
    // The next start queues it again and runs it.
    let state = Arc::new(state);
    // One job runner at a time on the shared SQLite store: a runner starting up queues
    // again whatever the store shows running (one process per SQLite store runs jobs).
    let _one_runner = ONE_RUNNER.lock().await;
    let runner = service::start_background(state.clone(), "in-process", tokio::sync::watch::channel(false).1);
    let app = service::router(state.clone());
    let done = wait_for(&app, &format!("/v1/jobs/{id}")).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["result"]["outcome"]["Imported"]["inserted"], 12);
    runner.abort();
}

#[tokio::test]
async fn bearer_token_guards_writes_and_leaves_reads_open() {
    let (store_dir, mut state) = state_with_fresh_store().await;
    state.token = Some("s3cret-token".into());
    let app = service::router(Arc::new(state));
    // Below the import root (`imports` beside the store).
    let tables = tempfile::tempdir_in(store_dir.path().join("imports")).unwrap();
    let body = json!({"kind": "import-spmd", "dir": tables.path()}).to_string();
    let (s, v, _) = call_with(&app, "POST", "/v1/jobs", &body, None).await;
    assert_eq!((s, v["code"].as_str()), (StatusCode::UNAUTHORIZED, Some("unauthorized")));
    assert!(!v.to_string().contains("s3cret"), "the token never appears in answers");
    assert_eq!(call_with(&app, "POST", "/v1/jobs", &body, Some("wrong")).await.0, StatusCode::UNAUTHORIZED);
    assert_eq!(call_with(&app, "POST", "/v1/jobs", &body, Some("s3cret-token")).await.0, StatusCode::ACCEPTED);
    assert_eq!(call(&app, "GET", "/v1/jobs", None).await.0, StatusCode::OK);
    let body = r#"{"state": {"dx": 12, "dv": -3, "dy": 1.5, "speed": 10}}"#;
    let (s, _) = call(&app, "POST", "/v1/safety/value", Some(body)).await;
    assert_eq!(s, StatusCode::OK, "queries stay open");
}

const OBSERVATION: &str =
    r#"{"dx": 12.0, "dv": -6.0, "dy": 0.4, "speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}"#;

#[tokio::test]
async fn action_recommendations_with_and_without_the_filter() {
    let app = app().await;
    let body = format!(r#"{{"policy": "ours", "observation": {OBSERVATION}}}"#);
    let (s, v) = call(&app, "POST", "/v1/actions/recommend", Some(&body)).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let q = v["q_values"].as_array().unwrap();
    let config = config();
    assert_eq!(q.len(), config.navigation.accel_levels * config.navigation.yaw_levels);
    // The action is the greedy one and is described.
    let best = q.iter().enumerate().max_by(|a, b| a.1.as_f64().unwrap().total_cmp(&b.1.as_f64().unwrap())).unwrap().0;
    assert_eq!(v["action"]["index"], best);
    assert_eq!(v["filtered"], false);
    assert!(v["action"]["accel"].is_f64() && v["action"]["yaw"].is_f64());
    // By default the run with the best validation return answers; any run can be asked for.
    let c = &config;
    let best_seed = cyclesafe::nav::training_seeds(&c.dqn)
        .map(|seed| {
            let id = cyclesafe::nav::PolicyId { name: cyclesafe::nav::PolicyName::Ours, seed };
            let meta = cyclesafe::artifact::policy_artifact::read_policy_meta(c.artifacts_dir(), id).unwrap();
            (meta.training.best_validation_return, std::cmp::Reverse(seed))
        })
        .max_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
        .unwrap()
        .1
        .0;
    assert_eq!(v["seed"], best_seed, "{v}");
    for seed in cyclesafe::nav::training_seeds(&c.dqn) {
        let body = format!(r#"{{"policy": "ours", "seed": {seed}, "observation": {OBSERVATION}}}"#);
        let (s, v) = call(&app, "POST", "/v1/actions/recommend", Some(&body)).await;
        assert_eq!((s, &v["seed"]), (StatusCode::OK, &json!(seed)), "{v}");
    }
    let body = format!(r#"{{"policy": "ours", "seed": 9999, "observation": {OBSERVATION}}}"#);
    let (s, v) = call(&app, "POST", "/v1/actions/recommend", Some(&body)).await;
    assert_eq!((s, &v["field"]), (StatusCode::NOT_FOUND, &json!("seed")), "{v}");
    // A cyclist 1.6 m ahead, closing at 8 m/s: the policy's action falls below the margin.
    // What the filter reports is what the value endpoint answers at its predictions: the
    // policy's action against the cyclist's best reply it reports (the corner of the box
    // that the endpoint values lowest), and the action taken against its own best reply;
    // what the backup keeps after it is no more than that.
    let close = r#"{"dx": 1.6, "dv": -8.0, "dy": 0.0, "speed": 12.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 40.0}"#;
    let body = format!(r#"{{"policy": "fisac19", "filter": true, "observations": [{OBSERVATION}, {close}]}}"#);
    let (s, v) = call(&app, "POST", "/v1/actions/recommendations", Some(&body)).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 2);
    let unsafe_one = &results[1];
    assert!(unsafe_one["predicted_value"].as_f64().unwrap() <= config.navigation.filter.margin, "{unsafe_one}");
    assert_eq!(unsafe_one["filtered_with"], "nominal", "fisac19's filter decides by V_nominal");
    let nav = cyclesafe::nav::NavSettings::from_config(&config);
    let loaded = cyclesafe::app::LoadedValue::load(&config, cyclesafe::reach::ValueFunctionName::Nominal).unwrap();
    let filter =
        cyclesafe::nav::SafetyFilter::new(&loaded.value, cyclesafe::app::recommend::filter_settings(&config, &nav))
            .unwrap();
    let obs: cyclesafe::nav::RawObservation = serde_json::from_str(close).unwrap();
    let b = config.dynamics.cyclist_nominal;
    let (a, w) = (b.accel, b.lateral_velocity);
    let corners = [[a.lo, w.lo], [a.lo, w.hi], [a.hi, w.lo], [a.hi, w.hi]];
    let served = async |action: cyclesafe::nav::Action, cyclist: [f64; 2]| {
        // The API's dv is v_c - v along the road; the prediction's is v_c - v cos(yaw).
        let e = filter.predict(&obs, action, cyclist);
        let (speed, vc) = (e.speed.unwrap(), e.cyclist_speed().unwrap());
        let state = json!({"dx": e.dx, "dv": vc - speed, "dy": e.dy, "speed": speed});
        let one = json!({"function": "nominal", "state": state}).to_string();
        call(&app, "POST", "/v1/safety/value", Some(&one)).await.1["value"].as_f64().unwrap()
    };
    let worst = async |action| {
        let mut m = f64::INFINITY;
        for d in corners {
            m = m.min(served(action, d).await);
        }
        m
    };
    let action_of = |v: &Value| nav.actions.get(v["index"].as_u64().unwrap() as usize);
    let (chosen, taken) = (action_of(&unsafe_one["policy_action"]), action_of(&unsafe_one["action"]));
    let reply: [f64; 2] = serde_json::from_value(unsafe_one["worst_cyclist"].clone()).unwrap();
    let predicted = unsafe_one["predicted_value"].as_f64().unwrap();
    assert_eq!(served(chosen, reply).await, predicted, "{unsafe_one}");
    assert_eq!(worst(chosen).await, predicted, "{unsafe_one}");
    let action_value = unsafe_one["action_value"].as_f64().unwrap();
    assert_eq!(worst(taken).await, action_value, "{unsafe_one}");
    assert!(unsafe_one["backup_value"].as_f64().is_some_and(f64::is_finite), "{unsafe_one}");
    assert_eq!(unsafe_one["action_rule"], "interpolated");
    assert_eq!(
        unsafe_one["filtered"].as_bool().unwrap(),
        unsafe_one["action"]["index"] != unsafe_one["policy_action"]["index"]
    );
}

#[tokio::test]
async fn action_recommendations_refuse_bad_requests_naming_the_field() {
    let app = app().await;
    // Unknown policy, empty batch, negative speed, a string for a number, a huge number.
    let cases = [
        (format!(r#"{{"policy": "nope", "observation": {OBSERVATION}}}"#), None),
        (r#"{"policy": "ours", "observations": []}"#.to_owned(), Some("observations")),
        (
            format!(
                r#"{{"policy": "ours", "observation": {}}}"#,
                OBSERVATION.replace("\"speed\": 11.0", "\"speed\": -1.0")
            ),
            Some("observation.speed"),
        ),
        (format!(r#"{{"policy": "ours", "observation": {}}}"#, OBSERVATION.replace("12.0", "\"12\"")), None),
        (format!(r#"{{"policy": "ours", "observation": {}}}"#, OBSERVATION.replace("12.0", "1e999")), None),
    ];
    for (body, field) in cases {
        let (s, v) = call(
            &app,
            "POST",
            if body.contains("observations") { "/v1/actions/recommendations" } else { "/v1/actions/recommend" },
            Some(&body),
        )
        .await;
        assert!(s.is_client_error(), "{body}: {s} {v}");
        assert!(v["code"].is_string() && v["detail"].is_string(), "{v}");
        if let Some(f) = field {
            assert_eq!(v["field"], f, "{body}: {v}");
        }
    }
}

/// Observations around the default one: cyclists ahead and behind, near and far, each side.
fn observations(n: usize) -> Vec<String> {
    (0..n)
        .map(|i| {
            let f = i as f64;
            format!(
                r#"{{"dx": {:.2}, "dv": {:.2}, "dy": {:.2}, "speed": {:.1}, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": {:.0}}}"#,
                -8.0 + 0.7 * f,
                -6.0 + 0.37 * (f % 9.0),
                -1.8 + 0.13 * (f % 11.0),
                8.0 + 0.3 * (f % 7.0),
                20.0 + 3.0 * f
            )
        })
        .collect()
}

/// Rows and calls a model's batcher has counted so far (`cyclesafe_batch_rows` sum and count).
async fn batch_rows(app: &axum::Router, model: &str) -> (f64, f64) {
    let (_, m) = call(app, "GET", "/metrics", None).await;
    let m = m.as_str().unwrap().to_owned();
    let find = |what: &str| -> f64 {
        let key = format!("cyclesafe_batch_rows_{what}{{model=\"{model}\"}} ");
        m.lines().find_map(|l| l.strip_prefix(&key)).map_or(0.0, |v| v.parse().unwrap())
    };
    (find("sum"), find("count"))
}

/// Sends every body at once (one task each) and returns the answers in order.
async fn all_at_once(
    app: &axum::Router,
    uri: &'static str,
    bodies: impl Iterator<Item = String>,
) -> Vec<(StatusCode, Value)> {
    let tasks: Vec<_> = bodies
        .map(|body| {
            let app = app.clone();
            tokio::spawn(async move { call(&app, "POST", uri, Some(&body)).await })
        })
        .collect();
    let mut out = Vec::new();
    for t in tasks {
        out.push(t.await.unwrap());
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batched_recommendations_and_classifications_equal_single_ones_exactly() {
    // A 20 ms wait makes the model workers batch requests that arrive together.
    let mut c = config();
    c.service.batching.max_wait_us = 20_000;
    let state = Arc::new(AppState::load(c).await.unwrap());
    let app = service::router(state);
    let obs = observations(24);
    for filter in [false, true] {
        // One at a time: each request is a batch of one.
        let mut alone = Vec::new();
        for o in &obs {
            let body = format!(r#"{{"policy": "ours", "filter": {filter}, "observation": {o}}}"#);
            let (s, v) = call(&app, "POST", "/v1/actions/recommend", Some(&body)).await;
            assert_eq!(s, StatusCode::OK, "{v}");
            alone.push(v);
        }
        // All at once: answered from shared model calls.
        let model = format!("policy_ours_seed{}", alone[0]["seed"]);
        let before = batch_rows(&app, &model).await;
        let together = all_at_once(
            &app,
            "/v1/actions/recommend",
            obs.iter().map(|o| format!(r#"{{"policy": "ours", "filter": {filter}, "observation": {o}}}"#)),
        )
        .await;
        let after = batch_rows(&app, &model).await;
        let (rows, calls) = (after.0 - before.0, after.1 - before.1);
        assert!(rows > calls, "{model}: {rows} rows in {calls} calls: nothing was batched");
        for ((s, v), a) in together.iter().zip(&alone) {
            assert_eq!(*s, StatusCode::OK, "{v}");
            assert_eq!(v, a, "batched and single answers differ");
        }
        // And as one batch request.
        let body = format!(r#"{{"policy": "ours", "filter": {filter}, "observations": [{}]}}"#, obs.join(","));
        let (s, v) = call(&app, "POST", "/v1/actions/recommendations", Some(&body)).await;
        assert_eq!(s, StatusCode::OK, "{v}");
        assert_eq!(v["results"].as_array().unwrap(), &alone);
    }
    let samples: Vec<String> = (0..24)
        .map(|i| {
            format!(
                r#"{{"dx": {:.2}, "dv": {:.2}, "dy": {:.2}, "da": {:.2}}}"#,
                -9.0 + 0.8 * i as f64,
                -4.0 + 0.3 * i as f64,
                1.5 - 0.1 * i as f64,
                -0.5 + 0.05 * i as f64
            )
        })
        .collect();
    let mut alone = Vec::new();
    for smp in &samples {
        let (s, v) = call(&app, "POST", "/v1/comfort/classify", Some(&format!(r#"{{"samples": [{smp}]}}"#))).await;
        assert_eq!(s, StatusCode::OK, "{v}");
        alone.push(v["results"][0].clone());
    }
    let before = batch_rows(&app, "comfort_model").await;
    let together =
        all_at_once(&app, "/v1/comfort/classify", samples.iter().map(|smp| format!(r#"{{"samples": [{smp}]}}"#))).await;
    let after = batch_rows(&app, "comfort_model").await;
    for ((s, v), a) in together.iter().zip(&alone) {
        assert_eq!((*s, &v["results"][0]), (StatusCode::OK, a));
    }
    let (rows, calls) = (after.0 - before.0, after.1 - before.1);
    assert!(rows > calls, "comfort_model: {rows} rows in {calls} calls: nothing was batched");
    let (_, m) = call(&app, "GET", "/metrics", None).await;
    let m = m.as_str().unwrap();
    assert!(m.contains("cyclesafe_batch_queue_depth{model=\"comfort_model\"} 0"), "the queue is empty at rest");
}

#[tokio::test]
async fn evaluation_job_results_and_event_picture() {
    let state = Arc::new(AppState::load(config()).await.unwrap());
    // One job runner at a time on the shared SQLite store: a runner starting up queues
    // again whatever the store shows running (one process per SQLite store runs jobs).
    let _one_runner = ONE_RUNNER.lock().await;
    let runner = service::start_background(state.clone(), "in-process", tokio::sync::watch::channel(false).1);
    let app = service::router(state.clone());
    let (s, v, location) = call_with(&app, "POST", "/v1/jobs", r#"{"kind": "evaluate"}"#, None).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    let location = location.unwrap();
    let done = wait_for(&app, &location).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    let (s, r) = call(&app, "GET", &format!("{location}/results"), None).await;
    assert_eq!(s, StatusCode::OK, "{r}");
    // Table I under both yardsticks, over the two seeds of the quick profile.
    let tables = r["summary"]["tables"].as_array().unwrap();
    let yardsticks: Vec<&str> = tables.iter().map(|t| t["scored_by"].as_str().unwrap()).collect();
    assert_eq!(yardsticks, ["comfort", "nominal"]);
    for t in tables {
        let policies: Vec<&str> =
            t["rows"].as_array().unwrap().iter().map(|row| row["policy"].as_str().unwrap()).collect();
        assert_eq!(policies, ["human", "fisac19", "fisac19+filter", "ours", "ours+filter"]);
        assert_eq!(t["per_seed"].as_array().unwrap().len(), 4 * 2);
        assert_eq!(t["differences"].as_array().unwrap().len(), 7);
        for row in t["rows"].as_array().unwrap() {
            let sf = &row["safety_factor"];
            assert!(sf["lo"].as_f64().unwrap() <= sf["estimate"].as_f64().unwrap(), "{row}");
        }
    }
    let events = config().evaluation.test_events;
    // The human once; per seed each policy alone and through the filter once per yardstick.
    assert_eq!(r["rows"].as_array().unwrap().len(), (1 + (1 + 2 + 1 + 2) * 2) * events);
    assert_eq!(r["scored_by"], "comfort");
    assert!(r["summary"]["markdown"].as_str().unwrap().contains("| ours+filter seed 22 |"));
    // Job states and finished jobs are metrics.
    let (_, m) = call(&app, "GET", "/metrics", None).await;
    let m = m.as_str().unwrap();
    assert!(m.contains("cyclesafe_jobs_finished_total{kind=\"evaluate\",status=\"succeeded\"} 1"), "{m}");
    assert!(m.lines().any(|l| l.starts_with("cyclesafe_jobs{status=\"succeeded\"}") && !l.ends_with(" 0")), "{m}");
    assert!(m.contains("cyclesafe_jobs{status=\"interrupted\"}"), "{m}");
    // The evaluated events can be drawn.
    let event = r["rows"][0]["event_id"].as_i64().unwrap();
    let req = Request::builder().uri(format!("/v1/pictures/event/{event}")).body(Body::empty()).unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    assert_eq!(resp.headers()["content-type"], "image/png");
    let png = axum::body::to_bytes(resp.into_body(), usize::MAX).await.unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    let (s, v) = call(&app, "GET", &format!("/v1/pictures/event/{event}?format=svg&run=999999"), None).await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{v}");
    // Results of a job that is not an evaluation, of an unknown job; a queued job cancelled.
    let (s, _) = call(&app, "GET", &format!("/v1/jobs/{}/results", uuid::Uuid::new_v4()), None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    let (s, _) = call(&app, "GET", "/v1/jobs/nope/results", None).await;
    assert_eq!(s, StatusCode::BAD_REQUEST, "not a job id");
    runner.abort();
    let _ = runner.await;
    let (_, v, location) =
        call_with(&app, "POST", "/v1/jobs", r#"{"kind": "evaluate", "scored_by": "nominal"}"#, None).await;
    let location = location.unwrap();
    let (s, c, _) = call_with(&app, "POST", &format!("{location}/cancel"), "", None).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{c}");
    let (_, job) = call(&app, "GET", &location, None).await;
    assert_eq!(job["status"], "canceled", "{job} {v}");
    let (s, _) = call(&app, "GET", &format!("{location}/results"), None).await;
    assert_eq!(s, StatusCode::CONFLICT);
    let (s, v, _) = call_with(&app, "POST", "/v1/jobs", r#"{"kind": "evaluate", "scored_by": "best"}"#, None).await;
    assert!(s.is_client_error(), "{v}");
}

/// A one-layer ONNX policy `scores = W x + b` with `inputs` inputs, preferring action 0.
fn linear_policy(path: &Path, inputs: usize) {
    use cyclesafe::onnx::{Activation, DenseLayer, export_mlp};
    let outputs = 35;
    let weight = (0..inputs * outputs).map(|k| 0.01 * ((k % 7) as f32 - 3.0)).collect();
    let mut bias = vec![0.0; outputs];
    bias[0] = 1.0;
    let layer = DenseLayer { weight, bias, inputs, outputs, activation: Activation::Identity };
    std::fs::write(path, export_mlp(&[layer], "observation", "scores", "test")).unwrap();
}

#[tokio::test]
async fn users_policies_are_scored_by_the_evaluation_job_and_bad_files_refused() {
    let state = Arc::new(AppState::load(config()).await.unwrap());
    // One job runner at a time on the shared SQLite store: a runner starting up queues
    // again whatever the store shows running (one process per SQLite store runs jobs).
    let _one_runner = ONE_RUNNER.lock().await;
    let runner = service::start_background(state.clone(), "in-process", tokio::sync::watch::channel(false).1);
    let app = service::router(state.clone());
    // The import roots default to `imports` beside the store, in the fixture's root.
    let root = fixture().root.join("imports");
    std::fs::create_dir_all(&root).unwrap();
    let (good, narrow, garbage) = (root.join("mine.onnx"), root.join("narrow.onnx"), root.join("garbage.onnx"));
    linear_policy(&good, 7);
    linear_policy(&narrow, 5);
    std::fs::write(&garbage, b"not a model").unwrap();
    // A link inside the root to a file outside it, and a (sparse) file over the size limit.
    let (escape, huge) = (root.join("escape.onnx"), root.join("huge.onnx"));
    let _ = std::fs::remove_file(&escape);
    std::os::unix::fs::symlink("/etc/hostname", &escape).unwrap();
    std::fs::File::create(&huge).unwrap().set_len(cyclesafe::app::custom_policy::MAX_BYTES + 1).unwrap();
    let submit = |name: &str, path: &Path| json!({"kind": "evaluate", "policies": {name: path}}).to_string();
    for (path, status, says) in [
        (narrow.as_path(), StatusCode::UNPROCESSABLE_ENTITY, "input `observation` has shape [batch, 5]"),
        (garbage.as_path(), StatusCode::UNPROCESSABLE_ENTITY, "not an ONNX model"),
        (huge.as_path(), StatusCode::UNPROCESSABLE_ENTITY, "the most a policy file may have"),
        (Path::new("/etc/hostname"), StatusCode::NOT_FOUND, "below one of the import roots"),
        (escape.as_path(), StatusCode::NOT_FOUND, "below one of the import roots"),
        (&root.join("absent.onnx"), StatusCode::NOT_FOUND, "below one of the import roots"),
    ] {
        let (s, v, _) = call_with(&app, "POST", "/v1/jobs", &submit("bad", path), None).await;
        assert_eq!(s, status, "{path:?}: {v}");
        assert!(v["detail"].as_str().unwrap().contains(says), "{path:?}: {v}");
        assert_eq!(v["field"], "policies", "{v}");
    }
    let (s, v, _) = call_with(&app, "POST", "/v1/jobs", &submit("fisac19", &good), None).await;
    assert_eq!((s, &v["field"]), (StatusCode::UNPROCESSABLE_ENTITY, &json!("policies")), "a built-in name: {v}");
    // A relative path is relative to an import root.
    let (s, v, location) = call_with(&app, "POST", "/v1/jobs", &submit("mine", Path::new("mine.onnx")), None).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    let location = location.unwrap();
    let done = wait_for(&app, &location).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    let (_, r) = call(&app, "GET", &format!("{location}/results"), None).await;
    for t in r["summary"]["tables"].as_array().unwrap() {
        let rows: Vec<&str> = t["rows"].as_array().unwrap().iter().map(|row| row["policy"].as_str().unwrap()).collect();
        assert_eq!(rows, ["human", "fisac19", "fisac19+filter", "ours", "ours+filter", "mine"]);
        let mine: Vec<&str> = t["differences"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|d| d["a"] == "mine")
            .map(|d| d["b"].as_str().unwrap())
            .collect();
        assert_eq!(mine, ["human", "fisac19", "ours"]);
    }
    let events = config().evaluation.test_events;
    let rows = r["rows"].as_array().unwrap();
    assert_eq!(rows.iter().filter(|row| row["policy"] == "mine" && row["seed"].is_null()).count(), events);
    runner.abort();
    let _ = runner.await;
}

/// Defects a contract fuzzer found: each answer is now what the document says.
#[tokio::test]
async fn the_contract_holds_where_it_once_did_not() {
    let (_store_dir, mut state) = state_with_fresh_store().await;
    state.token = Some("t0ken".into());
    // One batch query at a time, one more waiting.
    state.cpu = cyclesafe::service::infer::CpuGate::new(1, 1);
    let state = Arc::new(state);
    let app = service::router(state.clone());
    // A number the model cannot have been trained on is an error, not a verdict.
    for (sample, field) in [
        (r#"{"dx": 1, "dv": -5, "dy": 0.2, "da": 1e39}"#, "samples[0].da"),
        (r#"{"dx": 1e300, "dv": -5, "dy": 0.2, "da": 0}"#, "samples[0].dx"),
    ] {
        let (s, v) = call(&app, "POST", "/v1/comfort/classify", Some(&format!(r#"{{"samples": [{sample}]}}"#))).await;
        assert_eq!((s, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some(field)), "{v}");
    }
    // Made-up methods fold into one label: /metrics does not grow with them.
    let metrics_len = |app: axum::Router| async move {
        let (_, m) = call(&app, "GET", "/metrics", None).await;
        m.as_str().unwrap().len()
    };
    for i in 0..50 {
        let _ = call(&app, &format!("XYZZY{i}"), "/healthz", None).await;
    }
    // The first scrape adds its own route's series to the next one.
    metrics_len(app.clone()).await;
    let before = metrics_len(app.clone()).await;
    for i in 50..550 {
        let (s, v) = call(&app, &format!("XYZZY{i}"), "/healthz", None).await;
        assert_eq!((s, v["code"].as_str()), (StatusCode::METHOD_NOT_ALLOWED, Some("method_not_allowed")));
    }
    let after = metrics_len(app.clone()).await;
    assert!(after <= before + 64, "/metrics grew from {before} to {after} bytes");
    let (_, m) = call(&app, "GET", "/metrics", None).await;
    assert!(m.as_str().unwrap().contains("method=\"other\""), "{m}");
    // 405 and 415 answer problems; so does 429, with Retry-After.
    let req = Request::builder().method("DELETE").uri("/v1/safety/value").body(Body::empty()).unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    assert_eq!(resp.status(), StatusCode::METHOD_NOT_ALLOWED);
    assert_eq!(resp.headers()["content-type"], "application/problem+json");
    let req = Request::builder()
        .method("POST")
        .uri("/v1/safety/value")
        .header("content-type", "text/plain")
        .body(Body::from(r#"{"state": {"dx": 1, "dv": 0, "dy": 0}}"#))
        .unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    assert_eq!(resp.status(), StatusCode::UNSUPPORTED_MEDIA_TYPE);
    let bytes = axum::body::to_bytes(resp.into_body(), usize::MAX).await.unwrap();
    let v: Value = serde_json::from_slice(&bytes).unwrap();
    assert_eq!(v["code"], "unsupported_media_type");
    // The CPU is taken and one request waits for it: the next is refused with Retry-After,
    // and the waiting one is answered once the CPU is free.
    let busy = state.cpu.enter().await.unwrap();
    let batch = r#"{"states": [{"dx": 1, "dv": 0, "dy": 0, "speed": 5}]}"#;
    let waiting = {
        let app = app.clone();
        tokio::spawn(async move { call(&app, "POST", "/v1/safety/values", Some(batch)).await })
    };
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    assert!(!waiting.is_finished(), "the second request waits its turn");
    let req = Request::builder()
        .method("POST")
        .uri("/v1/safety/values")
        .header("content-type", "application/json")
        .body(Body::from(batch))
        .unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    assert_eq!(resp.status(), StatusCode::TOO_MANY_REQUESTS);
    assert_eq!(resp.headers()["retry-after"], "1");
    drop(busy);
    assert_eq!(waiting.await.unwrap().0, StatusCode::OK);
    // The scheme name of the token is compared case-insensitively.
    for scheme in ["Bearer", "bearer", "BEARER"] {
        let req = Request::builder()
            .method("POST")
            .uri("/v1/jobs/none/cancel")
            .header("authorization", format!("{scheme} t0ken"))
            .body(Body::empty())
            .unwrap();
        // Past the token check: `none` is then not a job id.
        assert_eq!(app.clone().oneshot(req).await.unwrap().status(), StatusCode::BAD_REQUEST, "{scheme}");
    }
}

#[test]
fn a_server_on_a_network_address_needs_a_token_or_an_explicit_choice() {
    use cyclesafe::service::check_exposure;
    assert!(check_exposure("127.0.0.1:8080", false, false).is_ok());
    assert!(check_exposure("[::1]:8080", false, false).is_ok());
    let err = check_exposure("0.0.0.0:8080", false, false).unwrap_err().to_string();
    assert!(err.contains("CYCLESAFE_TOKEN") && err.contains("--allow-unauthenticated"), "{err}");
    assert!(check_exposure("0.0.0.0:8080", true, false).is_ok());
    assert!(check_exposure("0.0.0.0:8080", false, true).is_ok());
}

#[tokio::test]
async fn a_job_row_that_cannot_be_read_fails_and_does_not_block_the_queue() {
    let (_store_dir, state) = state_with_fresh_store().await;
    let store = &state.store;
    // A row of a kind this version does not know, queued before a good one.
    sqlx::query(
        "INSERT INTO jobs (id, kind, status, parameters, created_at) VALUES ('old', 'retrain', 'enqueued', '{}', '2000-01-01')",
    )
    .execute(store.pool())
    .await
    .unwrap();
    let id = common::enqueue(store, &JobSpec::from(cyclesafe::app::jobs::evaluate::Evaluate::default()), None).await;
    let claimed = cyclesafe::store::jobs::claim_next(store, TEST_CLAIMANT).await.unwrap().unwrap();
    assert_eq!(claimed.id, id, "the readable job is claimed");
    let (status, message): (String, String) =
        sqlx::query_as("SELECT status, message FROM jobs WHERE id = 'old'").fetch_one(store.pool()).await.unwrap();
    assert_eq!(status, "failed");
    assert!(message.contains("retrain"), "{message}");
    assert!(cyclesafe::store::jobs::claim_next(store, TEST_CLAIMANT).await.unwrap().is_none());
}

/// The metric names a PromQL text uses (`cyclesafe_*` and `process_*`), histogram series
/// reduced to their family.
fn metric_names(text: &str) -> std::collections::BTreeSet<String> {
    let mut names = std::collections::BTreeSet::new();
    let bytes = text.as_bytes();
    let mut i = 0;
    while i < bytes.len() {
        let starts = text[i..].starts_with("cyclesafe_") || text[i..].starts_with("process_");
        let boundary = i == 0 || !(bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_');
        if starts && boundary {
            let end = text[i..].find(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).map_or(text.len(), |n| i + n);
            let name = &text[i..end];
            let family = ["_bucket", "_sum", "_count"].iter().find_map(|s| name.strip_suffix(s)).unwrap_or(name);
            names.insert(family.to_owned());
            i = end;
        } else {
            i += 1;
        }
    }
    names
}

#[tokio::test]
async fn every_metric_the_grafana_dashboard_and_the_alerts_name_is_on_metrics() {
    let app = app().await;
    // Traffic on each model, so that every per-request family has a series.
    let obs = r#"{"policy": "ours", "observation": {"dx": 12.0, "dv": -6.0, "dy": 0.4, "speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}}"#;
    assert_eq!(call(&app, "POST", "/v1/actions/recommend", Some(obs)).await.0, StatusCode::OK);
    let sample = r#"{"samples": [{"dx": 10.0, "dv": -2.0, "dy": 1.0, "da": 0.0}]}"#;
    assert_eq!(call(&app, "POST", "/v1/comfort/classify", Some(sample)).await.0, StatusCode::OK);
    let state = r#"{"state": {"dx": 12.0, "dv": -3.0, "dy": 1.5, "speed": 10.0}}"#;
    assert_eq!(call(&app, "POST", "/v1/safety/value", Some(state)).await.0, StatusCode::OK);
    let (_, m) = call(&app, "GET", "/metrics", None).await;
    let exposed: std::collections::BTreeSet<String> = m
        .as_str()
        .unwrap()
        .lines()
        .filter_map(|l| l.strip_prefix("# TYPE ").and_then(|t| t.split(' ').next()))
        .map(str::to_owned)
        .collect();
    assert!(exposed.contains("process_resident_memory_bytes") && exposed.contains("cyclesafe_build_info"));
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy");
    let dashboard: Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("grafana/cyclesafe.json")).unwrap()).unwrap();
    let exprs: Vec<String> = dashboard["panels"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|p| p["targets"].as_array().unwrap().iter().map(|t| t["expr"].as_str().unwrap().to_owned()))
        .collect();
    let alerts = std::fs::read_to_string(root.join("prometheus/alerts.yaml")).unwrap();
    for (what, text) in [("the Grafana dashboard", exprs.join("\n")), ("the alert rules", alerts)] {
        let named = metric_names(&text);
        assert!(named.len() >= 5, "{what} names metrics: {named:?}");
        let missing: Vec<&String> = named.iter().filter(|n| !exposed.contains(*n)).collect();
        assert!(missing.is_empty(), "{what} names metrics that /metrics does not show: {missing:?}");
    }
}

#[tokio::test]
async fn cors_answers_only_the_configured_origins() {
    let mut c = config();
    c.service.cors_origins = vec!["https://dash.example.org".into()];
    let app = service::router(Arc::new(AppState::load(c).await.unwrap()));
    let preflight = |origin: &'static str| {
        Request::builder()
            .method("OPTIONS")
            .uri("/v1/safety/value")
            .header("origin", origin)
            .header("access-control-request-method", "POST")
            .header("access-control-request-headers", "content-type")
            .body(Body::empty())
            .unwrap()
    };
    let allowed = app.clone().oneshot(preflight("https://dash.example.org")).await.unwrap();
    assert_eq!(allowed.headers()["access-control-allow-origin"], "https://dash.example.org");
    let other = app.clone().oneshot(preflight("https://elsewhere.example.org")).await.unwrap();
    assert!(other.headers().get("access-control-allow-origin").is_none());
    // None configured (the default): no CORS headers at all.
    let plain = service::router(Arc::new(AppState::load(config()).await.unwrap()));
    let r = plain.oneshot(preflight("https://dash.example.org")).await.unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none());
    // A configured origin must be an origin.
    let bad = Config::load(Some("quick"), None, &["service.cors_origins=[\"https://x.org/path\"]".to_owned()]);
    assert!(bad.unwrap_err().to_string().contains("service.cors_origins"));
}

#[test]
fn access_log_lines_as_json_or_as_plain_text_without_colour_codes() {
    let dir = tempfile::tempdir().unwrap();
    for format in ["json", "text"] {
        let path = dir.path().join(format!("{format}.log"));
        let log = std::fs::File::create(&path).unwrap();
        let (server, port) =
            spawn_server_with(&overrides(&fixture().root), &fixture().root, &["--log-format", format], log.into(), &[]);
        let answer = http(
            port,
            "GET /healthz HTTP/1.1\r\nHost: localhost\r\nx-request-id: probe-17\r\nConnection: close\r\n\r\n",
        );
        assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
        // The line is written once the answer is sent; give the writer a moment.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        let text = loop {
            let text = std::fs::read_to_string(&path).unwrap();
            if text.contains("probe-17") || std::time::Instant::now() > deadline {
                break text;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        };
        stop(server);
        assert!(!text.contains('\u{1b}'), "no ANSI codes when standard error is a file: {text}");
        let line = text.lines().find(|l| l.contains("probe-17")).unwrap_or_else(|| panic!("no access line: {text}"));
        if format == "json" {
            let v: Value = serde_json::from_str(line).unwrap();
            assert_eq!(v["level"], "INFO", "{v}");
            assert_eq!(v["target"], "cyclesafe::access", "{v}");
            let f = &v["fields"];
            assert_eq!(
                (f["method"].as_str(), f["route"].as_str(), f["status"].as_u64()),
                (Some("GET"), Some("/healthz"), Some(200)),
                "{v}"
            );
            assert!(f["latency_ms"].as_str().unwrap().parse::<f64>().unwrap() >= 0.0, "{v}");
        } else {
            assert!(line.contains("INFO") && line.contains("method=GET") && line.contains("status=200"), "{line}");
        }
    }
}

#[tokio::test]
async fn value_functions_are_served_as_npy_with_their_grid() {
    let app = app().await;
    let (s, index) = call(&app, "GET", "/v1/value-functions", None).await;
    assert_eq!(s, StatusCode::OK);
    let listed: Vec<&str> =
        index["value_functions"].as_array().unwrap().iter().map(|v| v["name"].as_str().unwrap()).collect();
    assert_eq!(listed, ["nominal", "comfort"]);
    let nominal = &index["value_functions"][0];
    let req = Request::builder().uri("/v1/value-functions/nominal").body(Body::empty()).unwrap();
    let response = app.clone().oneshot(req).await.unwrap();
    assert_eq!(response.status(), StatusCode::OK);
    let grid = response.headers()["x-grid"].to_str().unwrap().to_owned();
    let etag = response.headers()["etag"].to_str().unwrap().to_owned();
    let bytes = axum::body::to_bytes(response.into_body(), usize::MAX).await.unwrap();
    use sha2::Digest;
    let sha = format!("{:x}", sha2::Sha256::digest(&bytes));
    assert_eq!(etag, format!("\"{sha}\""), "the ETag is the bytes' sha256");
    assert_eq!(nominal["sha256"], sha.as_str(), "the index lists the same hash");
    let artifact = config().artifacts_dir().join("value_nominal.npy");
    assert_eq!(sha, format!("{:x}", sha2::Sha256::digest(std::fs::read(&artifact).unwrap())), "the artifact's bytes");
    assert!(
        grid.starts_with("dx=") && grid.contains("; vc=") && grid.contains("; dy=") && grid.contains("; v="),
        "{grid}"
    );
    assert_eq!(nominal["game"], "speed-4d");
    let axes: Vec<&str> = nominal["axes"].as_array().unwrap().iter().map(|a| a["name"].as_str().unwrap()).collect();
    assert_eq!(axes, ["dx", "vc", "dy", "v"]);
    // numpy reads it as the artifact, on the grid the headers give.
    let served = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(served.path(), &bytes).unwrap();
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join(".cache/venv/bin/python");
    let out = Command::new(&python)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_exports.py"))
        .arg(&artifact)
        .arg("--npy")
        .arg(served.path())
        .args(["--grid", &grid])
        .output()
        .unwrap_or_else(|e| panic!("{}: {e} (run scripts/setup.sh)", python.display()));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (s, v) = call(&app, "GET", "/v1/value-functions/elsewhere", None).await;
    assert_eq!(s, StatusCode::NOT_FOUND, "{v}");
}

#[tokio::test]
async fn a_planned_trajectory_is_checked_state_by_state() {
    let app = app().await;
    // Closing in on the cyclist from behind, in its lane: safe at first, then unsafe.
    let states: Vec<Value> =
        (0..40).map(|k| json!({"dx": 18.0 - 0.5 * k as f64, "dv": -5.0, "dy": 0.3, "speed": 12.0})).collect();
    let body = json!({"function": "comfort", "dt": 0.1, "states": states, "margin": 0.5}).to_string();
    let (s, v) = call(&app, "POST", "/v1/safety/trajectory", Some(&body)).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 40);
    let mut values = Vec::new();
    for (k, state) in states.iter().enumerate() {
        let one = json!({"function": "comfort", "state": state}).to_string();
        let (_, single) = call(&app, "POST", "/v1/safety/value", Some(&one)).await;
        assert_eq!(results[k], single, "state {k} is answered as alone");
        values.push(single["value"].as_f64().unwrap());
    }
    let min = values.iter().copied().fold(f64::INFINITY, f64::min);
    assert_eq!(v["min_value"].as_f64().unwrap(), min);
    let k_min = values.iter().position(|&x| x == min).unwrap();
    assert_eq!(v["min_at"], json!({"index": k_min, "t": k_min as f64 * 0.1}));
    let first_unsafe = values.iter().position(|&x| x <= 0.0).expect("the trajectory enters the unsafe set");
    assert_eq!(v["first_unsafe"]["index"], first_unsafe);
    // The filter steps in at each step whose next state has V <= margin.
    let steps: Vec<usize> = (1..40).filter(|&k| values[k] <= 0.5).map(|k| k - 1).collect();
    let got: Vec<usize> =
        v["filter_steps"].as_array().unwrap().iter().map(|m| m["index"].as_u64().unwrap() as usize).collect();
    assert_eq!(got, steps);
    assert_eq!(v["filter_first_step_in"]["index"], steps[0]);
    assert!(steps[0] < first_unsafe, "the filter steps in before the state turns unsafe");
    let bad = json!({"dt": 0.0, "states": [{"dx": 1.0, "dv": 0.0, "dy": 0.0, "speed": 5.0}]}).to_string();
    let (s, v) = call(&app, "POST", "/v1/safety/trajectory", Some(&bad)).await;
    assert_eq!((s, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("dt")), "{v}");
    // A state without the speed is named.
    let bad = json!({"dt": 0.1, "states": [{"dx": 1.0, "dv": 0.0, "dy": 0.0, "speed": 5.0}, {"dx": 1.0, "dv": 0.0, "dy": 0.0}]});
    let (s, v) = call(&app, "POST", "/v1/safety/trajectory", Some(&bad.to_string())).await;
    assert_eq!((s, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("states[1].speed")), "{v}");
}

/// The fixture's nominal value function and its sidecar.
fn nominal_value() -> (cyclesafe::reach::ValueFunction, cyclesafe::artifact::ValueFunctionMeta) {
    let c = config();
    cyclesafe::artifact::load_value_function(c.artifacts_dir(), cyclesafe::reach::ValueFunctionName::Nominal, &c)
        .unwrap()
}

#[tokio::test]
async fn every_value_answer_carries_the_time_to_unsafe_and_may_ask_for_a_horizon() {
    use cyclesafe::reach::{Encounter, TimeToUnsafe};
    let app = app().await;
    let c = config();
    let (vf, meta) = nominal_value();
    let horizon = meta.horizon;
    assert_eq!(meta.converged, Some(true));
    // States at the grid's nodes near the collision (dx, v_c, dy at nodes, the vehicle at
    // 10 m/s, a node of its axis), where the value at a slice's horizon and the time to
    // unsafe are the nodes' own; and states between the nodes.
    let speed = 10.0;
    let grid = vf.grid().clone();
    let node = |i: usize, j: usize, k: usize| {
        let (x, vc, y) = (grid.axes[0].coordinate(i), grid.axes[1].coordinate(j), grid.axes[2].coordinate(k));
        [x, vc - speed, y]
    };
    let on_nodes: Vec<[f64; 3]> = (0..60).map(|i| node(7 + i % 10, i % 6, 2 + (i / 10) % 5)).collect();
    let between: Vec<[f64; 3]> =
        (0..40).map(|i| [-6.0 + 0.4 * i as f64, -6.0 + 0.2 * (i % 30) as f64, -1.0 + 0.05 * (i % 40) as f64]).collect();
    let body = |s: [f64; 3], h: Option<f64>| {
        let mut b = json!({"state": {"dx": s[0], "dv": s[1], "dy": s[2], "speed": speed}});
        if let Some(h) = h {
            b["horizon"] = json!(h);
        }
        b.to_string()
    };
    let slices = meta.tube_horizons.clone();
    assert!(slices.len() >= 2 && slices[0] <= 1.0 + 1e-9, "{slices:?}");
    let (mut within, mut beyond) = (0, 0);
    for (s, at_node) in on_nodes.iter().map(|s| (s, true)).chain(between.iter().map(|s| (s, false))) {
        let e = Encounter::with_speed(*s, speed);
        let (st, full) = call(&app, "POST", "/v1/safety/value", Some(&body(*s, None))).await;
        assert_eq!(st, StatusCode::OK, "{full}");
        assert_eq!(full["horizon"], json!(horizon));
        // The solver module's one function gives the time.
        let want = vf.time_to_unsafe(&e).unwrap().expect("the artifact keeps the times");
        match want {
            TimeToUnsafe::Within(t) => {
                within += 1;
                assert_eq!(full["time_to_unsafe"].as_f64(), Some(t), "{s:?}");
            }
            TimeToUnsafe::Beyond => {
                beyond += 1;
                assert_eq!(full["time_to_unsafe"], Value::Null, "{s:?}");
            }
        }
        // Inside the collision disc the time is 0 (the value interpolated between nodes
        // may be slightly positive near the disc's edge); elsewhere the state is unsafe over
        // the whole horizon exactly when there is a time to unsafe.
        let in_disc = s[0].hypot(s[2]) <= c.dynamics.collision_radius;
        if in_disc {
            assert_eq!(want, TimeToUnsafe::Within(0.0), "{s:?}");
        } else {
            assert_eq!(full["unsafe"].as_bool(), Some(want != TimeToUnsafe::Beyond), "{s:?}: {full}");
        }
        // Asking for T is not asking.
        let (_, at_t) = call(&app, "POST", "/v1/safety/value", Some(&body(*s, Some(horizon)))).await;
        assert_eq!(at_t, full, "{s:?}");
        for h in [0.35, slices[0], slices[1]] {
            let (st, at_h) = call(&app, "POST", "/v1/safety/value", Some(&body(*s, Some(h)))).await;
            assert_eq!(st, StatusCode::OK, "{at_h}");
            assert_eq!(at_h["horizon"], json!(h));
            assert_eq!(at_h["time_to_unsafe"], full["time_to_unsafe"], "the time is over the whole horizon");
            // The avoid tube only grows: V at a shorter horizon is no smaller (up to the
            // rounding of values kept as f32).
            let (short, long) = (at_h["value"].as_f64().unwrap(), full["value"].as_f64().unwrap());
            assert!(short >= long - 1e-6 * (1.0 + long.abs()), "{s:?} at {h}: {at_h} vs {full}");
            // At a node and a kept slice's horizon: unsafe within h exactly when the time to
            // unsafe is at most h.
            if at_node && slices.contains(&h) && !in_disc {
                let soon = want.seconds().is_some_and(|t| t <= h + 1e-9);
                assert_eq!(at_h["unsafe"].as_bool(), Some(soon), "{s:?} at {h}: {at_h} ({want:?})");
            }
            let q = vf.query_at_horizon(&e, h).unwrap().unwrap();
            assert_eq!(at_h["value"].as_f64(), Some(q.value));
            assert_eq!(at_h["optimal_control"]["accel"].as_f64(), Some(q.optimal_control.accel));
        }
        // GET answers the same as POST.
        let uri = format!("/v1/safety/value?dx={}&dv={}&dy={}&speed={speed}&horizon=1", s[0], s[1], s[2]);
        let (st, got) = call(&app, "GET", &uri, None).await;
        let (_, posted) = call(&app, "POST", "/v1/safety/value", Some(&body(*s, Some(1.0)))).await;
        assert_eq!((st, &got), (StatusCode::OK, &posted), "{uri}");
    }
    assert!(within > 5 && beyond > 5, "{within} within, {beyond} beyond");
    // The batch answers each state as alone, at the asked horizon.
    let batch = json!({"horizon": 1.5, "states": between.iter().map(|s| json!({"dx": s[0], "dv": s[1], "dy": s[2], "speed": speed})).collect::<Vec<_>>()});
    let (st, v) = call(&app, "POST", "/v1/safety/values", Some(&batch.to_string())).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    for (k, s) in between.iter().enumerate() {
        let (_, one) = call(&app, "POST", "/v1/safety/value", Some(&body(*s, Some(1.5)))).await;
        assert_eq!(v["results"][k], one, "{s:?}");
    }
    // A value that converged at T answers a longer horizon, up to the game's cap (the quick
    // profile's 15 s), with itself, and says it is the value at T.
    assert!(horizon < 15.0, "the quick nominal value converges before its cap, at {horizon} s");
    let (st, past) = call(&app, "POST", "/v1/safety/value", Some(&body([5.0, -1.0, 0.0], Some(horizon + 0.5)))).await;
    let (_, at_t) = call(&app, "POST", "/v1/safety/value", Some(&body([5.0, -1.0, 0.0], Some(horizon)))).await;
    assert_eq!((st, &past), (StatusCode::OK, &at_t));
}

#[tokio::test]
async fn value_requests_refuse_bad_fields_and_answer_http_caches() {
    let app = app().await;
    let (_, meta) = nominal_value();
    // Horizons outside (0, cap], or not numbers, are refused naming the field.
    for h in [json!(0.0), json!(-1.0), json!(15.5)] {
        let b = json!({"state": {"dx": 5.0, "dv": -1.0, "dy": 0.0, "speed": 5.0}, "horizon": h}).to_string();
        let (st, v) = call(&app, "POST", "/v1/safety/value", Some(&b)).await;
        assert_eq!((st, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("horizon")), "{h}: {v}");
    }
    for h in [json!(null), json!("1.0")] {
        let b = json!({"state": {"dx": 5.0, "dv": -1.0, "dy": 0.0, "speed": 5.0}, "horizon": h}).to_string();
        let (st, v) = call(&app, "POST", "/v1/safety/value", Some(&b)).await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{h}: {v}");
        assert!(v["detail"].as_str().is_some_and(|d| d.contains("horizon") || d.contains("f64")), "{v}");
    }
    for uri in
        ["/v1/safety/value?dx=1&dv=0&dy=0&speed=5&horizon=16", "/v1/safety/value?dx=1&dv=0&dy=0&speed=5&horizon=NaN"]
    {
        let (st, v) = call(&app, "GET", uri, None).await;
        assert_eq!((st, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("horizon")), "{uri}: {v}");
    }
    for uri in ["/v1/safety/value?dx=1&dv=0", "/v1/safety/value?dx=a&dv=0&dy=0", "/v1/safety/value?dx=1&dv=0&dy=0&x=1"]
    {
        let (st, v) = call(&app, "GET", uri, None).await;
        assert_eq!(st, StatusCode::BAD_REQUEST, "{uri}: {v}");
    }
    // A field out of range is named as in the query string; so is the missing speed.
    let (st, v) = call(&app, "GET", "/v1/safety/value?dx=1e9&dv=0&dy=0&speed=5", None).await;
    assert_eq!((st, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("dx")), "{v}");
    let (st, v) = call(&app, "GET", "/v1/safety/value?dx=1&dv=0&dy=0", None).await;
    assert_eq!((st, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("speed")), "{v}");
    // HTTP caches: the artifact set is the ETag, and a match is 304 without a body.
    let get_at = |uri: &str, tag: Option<String>| {
        let mut req = Request::builder().uri(uri);
        if let Some(t) = tag {
            req = req.header("if-none-match", t);
        }
        app.clone().oneshot(req.body(Body::empty()).unwrap())
    };
    let get = |tag: Option<String>| get_at("/v1/safety/value?dx=8&dv=-4&dy=0.3&speed=10", tag);
    let first = get(None).await.unwrap();
    assert_eq!(first.status(), StatusCode::OK);
    let etag = first.headers()["etag"].to_str().unwrap().to_owned();
    let set = first.headers()["x-artifact-set"].to_str().unwrap().to_owned();
    let (tube, times) = (&meta.tube_npy_sha256[..16], &meta.ttu_npy_sha256[..16]);
    assert_eq!(etag, format!("\"{set}-{tube}-{times}-{}\"", env!("CARGO_PKG_VERSION")));
    // Another function's answer has another tag.
    let comfort =
        get_at("/v1/safety/value?dx=8&dv=-4&dy=0.3&speed=10&function=comfort", Some(etag.clone())).await.unwrap();
    assert_eq!(comfort.status(), StatusCode::OK);
    assert_ne!(comfort.headers()["etag"].to_str().unwrap(), etag);
    for tag in [etag.clone(), format!("W/{etag}"), format!("\"x\", {etag}"), "*".into()] {
        let again = get(Some(tag.clone())).await.unwrap();
        assert_eq!(again.status(), StatusCode::NOT_MODIFIED, "{tag}");
        assert_eq!(again.headers()["etag"].to_str().unwrap(), etag);
        assert!(axum::body::to_bytes(again.into_body(), usize::MAX).await.unwrap().is_empty());
    }
    assert_eq!(get(Some("\"other\"".into())).await.unwrap().status(), StatusCode::OK);
    // A request that cannot be answered is refused whatever the precondition says.
    let bad = get_at("/v1/safety/value?dx=8&dv=-4&dy=0.3&speed=10&horizon=99", Some(etag)).await.unwrap();
    assert_eq!(bad.status(), StatusCode::UNPROCESSABLE_ENTITY);
}

#[tokio::test]
async fn a_trajectory_reports_its_shortest_time_to_unsafe_and_the_map_is_drawn() {
    let app = app().await;
    let states: Vec<Value> =
        (0..30).map(|k| json!({"dx": 14.0 - 0.4 * k as f64, "dv": -4.0, "dy": 0.3, "speed": 10.0})).collect();
    let body = json!({"dt": 0.1, "states": states}).to_string();
    let (s, v) = call(&app, "POST", "/v1/safety/trajectory", Some(&body)).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let times: Vec<Option<f64>> =
        v["results"].as_array().unwrap().iter().map(|r| r["time_to_unsafe"].as_f64()).collect();
    let (k, t) = times
        .iter()
        .enumerate()
        .filter_map(|(k, t)| t.map(|t| (k, t)))
        .fold((0, f64::INFINITY), |b, (k, t)| if t < b.1 { (k, t) } else { b });
    assert!(t.is_finite(), "the trajectory comes within reach: {times:?}");
    assert_eq!(v["min_time_to_unsafe"].as_f64(), Some(t));
    assert_eq!(v["min_time_to_unsafe_at"]["index"], k);
    // A trajectory that stays clear has none.
    let far = json!({"dt": 0.1, "states": [{"dx": 30.0, "dv": 2.0, "dy": 3.0, "speed": 10.0}]}).to_string();
    let (_, v) = call(&app, "POST", "/v1/safety/trajectory", Some(&far)).await;
    assert_eq!((&v["min_time_to_unsafe"], &v["min_time_to_unsafe_at"]), (&Value::Null, &Value::Null), "{v}");
    // The picture of the time to unsafe of a slice.
    let req = Request::builder().uri("/v1/pictures/time-to-unsafe?dy=-0.5").body(Body::empty()).unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    assert_eq!((resp.status(), &resp.headers()["content-type"]), (StatusCode::OK, &"image/png".parse().unwrap()));
    let png = axum::body::to_bytes(resp.into_body(), usize::MAX).await.unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let (s, v) = call(&app, "GET", "/v1/pictures/time-to-unsafe?format=svg", None).await;
    assert_eq!(s, StatusCode::OK);
    let svg = v.as_str().unwrap();
    assert!(svg.contains("<svg") && svg.contains("time to unsafe [s]") && svg.contains("0.5 s"), "contours labelled");
    let (s, v) = call(&app, "GET", "/v1/pictures/time-to-unsafe?dy=9", None).await;
    assert_eq!((s, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("dy")));
}

/// A scene's observation fields split into the vehicle's and one cyclist's.
fn scene_parts(observation: &Value) -> (Value, Value) {
    let o = observation.as_object().unwrap();
    let pick = |keys: &[&str]| {
        Value::Object(keys.iter().filter_map(|k| o.get(*k).map(|v| ((*k).to_owned(), v.clone()))).collect())
    };
    (pick(&["speed", "lane_left", "lane_right", "goal_distance", "yaw"]), pick(&["dx", "dv", "dy"]))
}

#[tokio::test]
async fn a_scene_of_one_cyclist_answers_exactly_as_one_observation_and_more_cyclists_take_the_smallest() {
    let app = app().await;
    // Close, far, beside, behind, closing fast: with and without the filter, both policies.
    let observations = [
        json!({"dx": 12.0, "dv": -6.0, "dy": 0.4, "speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}),
        json!({"dx": 1.6, "dv": -8.0, "dy": 0.2, "speed": 12.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}),
        json!({"dx": 0.5, "dv": -2.0, "dy": 1.4, "speed": 8.0, "lane_left": 0.8, "lane_right": 2.6, "goal_distance": 30.0, "yaw": 0.05}),
        json!({"dx": -6.0, "dv": -3.0, "dy": 1.2, "speed": 9.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 80.0}),
        json!({"dx": 25.0, "dv": -14.0, "dy": -0.3, "speed": 20.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 90.0}),
    ];
    let mut replaced = 0;
    for o in &observations {
        for policy in ["fisac19", "ours"] {
            for filter in [false, true] {
                let single = json!({"policy": policy, "filter": filter, "observation": o}).to_string();
                let (s, one) = call(&app, "POST", "/v1/actions/recommend", Some(&single)).await;
                assert_eq!(s, StatusCode::OK, "{one}");
                let (vehicle, cyclist) = scene_parts(o);
                let scene = json!({"policy": policy, "filter": filter, "vehicle": vehicle, "cyclists": [cyclist]});
                let (s, v) = call(&app, "POST", "/v1/scenes/recommend", Some(&scene.to_string())).await;
                assert_eq!(s, StatusCode::OK, "{v}");
                // The same JSON, number for number (the same bits: both are printed exactly).
                assert_eq!(v["recommendation"], one, "{o} {policy} {filter}");
                assert_eq!((&v["critical"], &v["values"][0]), (&json!(0), &v["value"]), "{v}");
                assert!(v["conflict_scope"].as_str().unwrap().contains("no certificate"), "{v}");
                replaced += usize::from(one["filtered"] == true);
            }
        }
    }
    assert!(replaced > 0, "some of these the filter replaces, so its scene path is exercised");

    // Two cyclists: the critical one is the smaller value, the scene's value that value, and
    // the filter's action keeps no more than either cyclist alone would allow.
    let (vehicle, near) = scene_parts(&observations[1]);
    let far = json!({"dx": 30.0, "dv": -1.0, "dy": -1.5});
    let scene = json!({"policy": "ours", "filter": true, "vehicle": vehicle, "cyclists": [far, near]});
    let (s, v) = call(&app, "POST", "/v1/scenes/recommend", Some(&scene.to_string())).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let values: Vec<f64> = v["values"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    assert!(values[1] < values[0], "the near cyclist is the critical one: {v}");
    assert_eq!((&v["critical"], v["value"].as_f64()), (&json!(1), Some(values[1])), "{v}");
    assert!(v["limiting"].is_u64() && v["conflict"].is_boolean(), "{v}");
    let near_alone = json!({"policy": "ours", "filter": true, "vehicle": vehicle, "cyclists": [near]});
    let (_, alone) = call(&app, "POST", "/v1/scenes/recommend", Some(&near_alone.to_string())).await;
    assert_eq!(
        v["recommendation"]["policy_action"], alone["recommendation"]["policy_action"],
        "the policy saw the critical cyclist"
    );
    let kept = |a: &Value| a["recommendation"]["backup_value"].as_f64().unwrap_or(f64::NEG_INFINITY);
    if v["recommendation"]["action"] == alone["recommendation"]["action"] {
        assert!(kept(&v) <= kept(&alone) + 1e-12, "a scene's value is the smallest over its cyclists: {v} {alone}");
    }

    // Bad scenes: no cyclists, two alike, too many, a field out of range, each named.
    let refused = |scene: Value| {
        let app = app.clone();
        async move {
            let (s, v) = call(&app, "POST", "/v1/scenes/recommend", Some(&scene.to_string())).await;
            assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{scene}: {v}");
            v["field"].as_str().unwrap_or_default().to_owned()
        }
    };
    let base = |cyclists: Value| json!({"policy": "ours", "vehicle": vehicle, "cyclists": cyclists});
    assert_eq!(refused(base(json!([]))).await, "cyclists");
    assert_eq!(refused(base(json!([near, far, near]))).await, "cyclists[2]");
    let many: Vec<Value> = (0..65).map(|i| json!({"dx": 5.0 + f64::from(i), "dv": 0.0, "dy": 1.0})).collect();
    assert_eq!(refused(base(json!(many))).await, "cyclists");
    assert_eq!(refused(base(json!([{"dx": 5.0, "dv": 0.0, "dy": 5000.0}]))).await, "cyclists[0].dy");
    let mut slow = json!({"policy": "ours", "vehicle": vehicle, "cyclists": [near]});
    slow["vehicle"]["speed"] = json!(-1.0);
    assert_eq!(refused(slow).await, "vehicle.speed");
}

#[tokio::test]
async fn a_scenes_values_are_each_cyclists_and_its_value_the_smallest() {
    let app = app().await;
    let cyclists = json!([{"dx": 30.0, "dv": -1.0, "dy": -1.5}, {"dx": 3.0, "dv": -7.0, "dy": 0.3}, {"dx": -4.0, "dv": 2.0, "dy": 1.4}]);
    let states: Vec<Value> = cyclists
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let mut s = c.clone();
            s["speed"] = json!(11.0);
            s
        })
        .collect();
    for function in ["nominal", "comfort"] {
        let batch = json!({"function": function, "states": states}).to_string();
        let (s, each) = call(&app, "POST", "/v1/safety/values", Some(&batch)).await;
        assert_eq!(s, StatusCode::OK, "{each}");
        let scene = json!({"function": function, "speed": 11.0, "cyclists": cyclists, "conflict": true}).to_string();
        let (s, v) = call(&app, "POST", "/v1/scenes/value", Some(&scene)).await;
        assert_eq!(s, StatusCode::OK, "{v}");
        // Each cyclist's answer is the batch's, exactly; the scene's value is the smallest.
        assert_eq!(v["results"], each["results"], "{function}");
        let values: Vec<f64> =
            each["results"].as_array().unwrap().iter().map(|r| r["value"].as_f64().unwrap()).collect();
        let smallest = values.iter().copied().fold(f64::INFINITY, f64::min);
        assert_eq!(v["value"].as_f64(), Some(smallest), "{v}");
        assert_eq!(values[v["critical"].as_u64().unwrap() as usize], smallest, "{v}");
        assert!(v["conflict"].is_boolean() && v["conflict_scope"].as_str().unwrap().contains("no certificate"), "{v}");
        // Not asked for, the flag is not looked for; the values are the same.
        let unasked = json!({"function": function, "speed": 11.0, "cyclists": cyclists}).to_string();
        let (_, w) = call(&app, "POST", "/v1/scenes/value", Some(&unasked)).await;
        assert_eq!((w["results"].clone(), w["conflict"].is_null()), (v["results"].clone(), true), "{w}");
    }
    // Refused, named: a field out of range, the speed missing (the game with speed), two alike.
    for (scene, field) in [
        (json!({"speed": 11.0, "cyclists": [{"dx": 3.0, "dv": -7.0, "dy": 3000.0}]}), "cyclists[0].dy"),
        (json!({"cyclists": [{"dx": 3.0, "dv": -7.0, "dy": 0.3}]}), "speed"),
        (json!({"speed": 45.0, "cyclists": [{"dx": 3.0, "dv": -7.0, "dy": 0.3}]}), "speed"),
        (
            json!({"speed": 11.0, "cyclists": [{"dx": 3.0, "dv": -7.0, "dy": 0.3}, {"dx": 3.0, "dv": -7.0, "dy": 0.3}]}),
            "cyclists[1]",
        ),
    ] {
        let (s, v) = call(&app, "POST", "/v1/scenes/value", Some(&scene.to_string())).await;
        assert_eq!((s, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some(field)), "{scene}: {v}");
    }
}

#[tokio::test]
async fn a_batch_of_scenes_answers_each_as_the_scene_operation_does() {
    let app = app().await;
    let scenes = json!([
        {"speed": 11.0, "cyclists": [{"dx": 30.0, "dv": -1.0, "dy": -1.5}, {"dx": 3.0, "dv": -7.0, "dy": 0.3}]},
        {"speed": 6.0, "cyclists": [{"dx": -4.0, "dv": 2.0, "dy": 1.4}]},
        {"speed": 20.0, "cyclists": [{"dx": 12.0, "dv": -9.0, "dy": 0.2}, {"dx": 14.0, "dv": -9.0, "dy": -1.0}, {"dx": 40.0, "dv": -3.0, "dy": 0.0}]}
    ]);
    let batch = json!({"function": "comfort", "horizon": 2.0, "scenes": scenes}).to_string();
    let (s, v) = call(&app, "POST", "/v1/scenes/values", Some(&batch)).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 3);
    for (scene, got) in scenes.as_array().unwrap().iter().zip(results) {
        let mut one = scene.clone();
        one["function"] = json!("comfort");
        one["horizon"] = json!(2.0);
        let (s, want) = call(&app, "POST", "/v1/scenes/value", Some(&one.to_string())).await;
        assert_eq!(s, StatusCode::OK, "{want}");
        assert_eq!(got, &want, "{scene}");
    }
    // Refused, named from the batch.
    let too_many = json!({"scenes": vec![json!({"speed": 1.0, "cyclists": [{"dx": 1.0, "dv": 0.0, "dy": 0.0}]}); 157]});
    for (body, field) in [
        (json!({"scenes": []}), "scenes"),
        (too_many, "scenes"),
        (
            json!({"scenes": [{"speed": 1.0, "cyclists": [{"dx": 1.0, "dv": 0.0, "dy": 0.0}]}, {"speed": 1.0, "cyclists": []}]}),
            "scenes[1].cyclists",
        ),
        (
            json!({"scenes": [{"speed": 1.0, "cyclists": [{"dx": 1.0, "dv": 0.0, "dy": 0.0}]}, {"cyclists": [{"dx": 1.0, "dv": 0.0, "dy": 0.0}]}]}),
            "scenes[1].speed",
        ),
        (
            json!({"scenes": [{"speed": 1.0, "cyclists": [{"dx": 1.0, "dv": 0.0, "dy": 3000.0}]}]}),
            "scenes[0].cyclists[0].dy",
        ),
        (
            json!({"horizon": 99.0, "scenes": [{"speed": 1.0, "cyclists": [{"dx": 1.0, "dv": 0.0, "dy": 0.0}]}]}),
            "horizon",
        ),
    ] {
        let (s, v) = call(&app, "POST", "/v1/scenes/values", Some(&body.to_string())).await;
        assert_eq!((s, v["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some(field)), "{body}: {v}");
        assert!(v["detail"].as_str().unwrap().starts_with(field), "{v}");
    }
}
