//! One admission for every door (docs/architecture.md, "Jobs"): `POST /v1/jobs` and
//! `cyclesafe jobs submit` refuse the same bad requests in the same words, keep the same
//! queue bound (a sweep's planned children included), and pin an evaluation of what is
//! served to the same artifact set.

use std::path::Path;
use std::sync::Arc;

use axum::http::StatusCode;
use cyclesafe::config::Config;
use cyclesafe::service::{self, state::AppState};
use serde_json::Value;

mod common;
use common::{fixture, overrides};

/// The fixture's artifacts with a store of the test's own and a queue bound of 3.
fn settings(store: &Path) -> Vec<String> {
    let mut o = overrides(&fixture().root);
    o[1] = format!("store.path={:?}", store.display().to_string());
    o.push("service.max_queued_jobs=3".into());
    o
}

/// The binary with `settings` and `args`: whether it succeeded, its standard output and error.
fn cli(settings: &[String], args: &[&str]) -> (bool, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cyclesafe"))
        .args(["--profile", "quick"])
        .args(settings.iter().flat_map(|o| ["--set".to_owned(), o.clone()]))
        .args(args)
        .current_dir(&fixture().root)
        .output()
        .unwrap();
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    (out.status.success(), text(&out.stdout), text(&out.stderr))
}

async fn call(app: &axum::Router, method: &str, uri: &str, body: &str) -> (StatusCode, Value) {
    let (status, body, _) = common::call_json(app, method, uri, body).await;
    (status, body)
}

/// Submits `job` at both doors: the API's status and body, and the command line's error.
async fn both(app: &axum::Router, settings: &[String], job: &str) -> (StatusCode, Value, String) {
    let (status, body) = call(app, "POST", "/v1/jobs", job).await;
    let (ok, out, err) = cli(settings, &["jobs", "submit", job]);
    assert!(!ok, "the command line queued {job}: {out}");
    (status, body, err)
}

#[tokio::test]
async fn every_door_refuses_the_same_requests_in_the_same_words_and_keeps_one_bound() {
    let dir = tempfile::tempdir().unwrap();
    let settings = settings(&dir.path().join("store.sqlite"));
    // The fixture's artifact set, published in this store: what the server serves and the
    // newest set the command line pins to.
    let (ok, set, err) = cli(&settings, &["sets", "publish"]);
    assert!(ok, "{err}");
    let set = set.trim().to_owned();
    let config = Config::load(Some("quick"), None, &settings).unwrap();
    let app = service::router(Arc::new(AppState::load(config).await.unwrap()));
    // A job that is not a sweep, for an evaluation that names it as one.
    let (s, solve) = call(&app, "POST", "/v1/jobs", r#"{"kind": "solve-value", "function": "nominal"}"#).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{solve}");
    let solve = solve["id"].as_str().unwrap().to_owned();
    let cases = [
        (
            r#"{"kind": "sweep", "policies": [], "seeds": [1]}"#.to_owned(),
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("policies"),
        ),
        (
            r#"{"kind": "train-policy", "policy": "ours", "seed": 1, "budget": 0}"#.to_owned(),
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("budget"),
        ),
        (r#"{"kind": "evaluate", "sweep": "nope"}"#.to_owned(), StatusCode::UNPROCESSABLE_ENTITY, Some("sweep")),
        (
            format!(r#"{{"kind": "evaluate", "sweep": "{}"}}"#, uuid::Uuid::new_v4()),
            StatusCode::NOT_FOUND,
            Some("sweep"),
        ),
        (format!(r#"{{"kind": "evaluate", "sweep": "{solve}"}}"#), StatusCode::CONFLICT, Some("sweep")),
        (r#"{"kind": "import-spmd", "dir": "no/such/folder"}"#.to_owned(), StatusCode::NOT_FOUND, Some("dir")),
        (
            r#"{"kind": "evaluate", "policies": {"mine": "missing.onnx"}}"#.to_owned(),
            StatusCode::NOT_FOUND,
            Some("policies"),
        ),
        // Four train-policy children planned, past the bound of 3: refused whole.
        (
            r#"{"kind": "sweep", "policies": ["fisac19"], "seeds": [1, 2, 3, 4]}"#.to_owned(),
            StatusCode::TOO_MANY_REQUESTS,
            None,
        ),
    ];
    for (job, status, field) in &cases {
        let (s, body, err) = both(&app, &settings, job).await;
        assert_eq!((s, body["field"].as_str()), (*status, *field), "{job}: {body}");
        let detail = body["detail"].as_str().unwrap();
        assert!(err.contains(detail), "{job}: the API says {detail:?}, the command line {err:?}");
    }
    let (_, page) = call(&app, "GET", "/v1/jobs", "").await;
    assert_eq!(page["total"], 1, "the refusals queued nothing: {page}");
    let pin = |job: &Value| job["artifact_set"].as_str().map(str::to_owned);
    let job = |id: String| {
        let app = app.clone();
        async move { call(&app, "GET", &format!("/v1/jobs/{}", id.trim()), "").await.1 }
    };
    // The server pins an evaluation of what is served to the set it serves.
    let (s, served) = call(&app, "POST", "/v1/jobs", r#"{"kind": "evaluate"}"#).await;
    assert_eq!((s, pin(&served)), (StatusCode::ACCEPTED, Some(set.clone())), "{served}");
    // The command line pins to what live servers serve: with none live, to none (whichever
    // server starts first runs it with its set); with one, to its set.
    let (ok, id, err) = cli(&settings, &["jobs", "submit", r#"{"kind": "evaluate"}"#]);
    assert!(ok, "{err}");
    assert_eq!(pin(&job(id).await), None);
    let store = cyclesafe::store::Store::open(&cyclesafe::store::StoreUrl::Sqlite(dir.path().join("store.sqlite")))
        .await
        .unwrap();
    let replica = cyclesafe::store::replicas::Replica {
        id: "replica-test".into(),
        artifact_set: set.clone(),
        address: "127.0.0.1:1".into(),
        version: "test".into(),
        started_at: String::new(),
        seen_at: String::new(),
    };
    cyclesafe::store::replicas::register(&store, &replica, &serde_json::json!([])).await.unwrap();
    let (ok, id, err) = cli(&settings, &["jobs", "submit", r#"{"kind": "evaluate"}"#]);
    assert!(ok, "{err}");
    assert_eq!(pin(&job(id).await), Some(set.clone()));
    // Three evaluations fill the bound; the fourth is refused at both doors in the same words.
    let (s, body, err) = both(&app, &settings, r#"{"kind": "evaluate"}"#).await;
    assert_eq!(s, StatusCode::TOO_MANY_REQUESTS, "{body}");
    let detail = body["detail"].as_str().unwrap();
    assert!(detail.contains("max_queued_jobs") && err.contains(detail), "{detail:?} / {err:?}");
    // A sweep whose three runs just fit is admitted; until it has enqueued them they count
    // against the bound, so a fourth run is refused.
    let (s, v) =
        call(&app, "POST", "/v1/jobs", r#"{"kind": "sweep", "policies": ["fisac19"], "seeds": [1, 2, 3]}"#).await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    let (s, body, err) = both(&app, &settings, r#"{"kind": "train-policy", "policy": "fisac19", "seed": 9}"#).await;
    assert_eq!(s, StatusCode::TOO_MANY_REQUESTS, "{body}");
    let detail = body["detail"].as_str().unwrap();
    assert!(detail.contains("planned by sweeps") && err.contains(detail), "{detail:?} / {err:?}");
    let (s, queued) = call(&app, "POST", "/v1/jobs", r#"{"kind": "solve-value", "function": "comfort"}"#).await;
    assert_eq!((s, queued["artifact_set"].clone()), (StatusCode::ACCEPTED, Value::Null), "only evaluations are pinned");
}
