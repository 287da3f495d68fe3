//! The edges of HTTP (docs/architecture.md, "The HTTP edge"), each checked where it once
//! failed: a half-sent request is disconnected; connections are bounded; a timed-out request
//! is counted and logged; an oversized `Content-Length` is refused at once; without a token
//! only loopback names are answered; a client's request id is kept only when plain; JSON
//! bodies are objects; job ids are UUIDs in any case; the queue of jobs is bounded; a token
//! must be long; a filtered recommendation says when its prediction lay off the grid.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::http::StatusCode;
use cyclesafe::config::Config;
use cyclesafe::service::{self, state::AppState};
use serde_json::Value;

mod common;
use common::{fixture, get, http, overrides, spawn_server, spawn_server_with, stop};

fn with(extra: &[&str]) -> Vec<String> {
    let mut o = overrides(&fixture().root);
    o.extend(extra.iter().map(|s| s.to_string()));
    o
}

/// Reads what the server sends until it closes the connection, or until `wait` passes
/// without more: what came, or `None` if nothing did and the connection is still open.
fn read_until_closed(stream: &mut TcpStream, wait: Duration) -> Option<String> {
    stream.set_read_timeout(Some(wait)).unwrap();
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => return Some(String::from_utf8_lossy(&out).into_owned()),
            Ok(n) => out.extend_from_slice(&buf[..n]),
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                return (!out.is_empty()).then(|| String::from_utf8_lossy(&out).into_owned());
            }
            Err(_) => return Some(String::from_utf8_lossy(&out).into_owned()),
        }
    }
}

#[test]
fn a_half_sent_request_is_disconnected_and_connections_are_bounded() {
    let root = &fixture().root;
    let (server, port) = spawn_server(&with(&["service.header_read_timeout=1.0", "service.max_connections=2"]), root);
    // Slowloris: headers that never end are cut off after the header-read timeout.
    let started = Instant::now();
    let mut slow = TcpStream::connect(("127.0.0.1", port)).unwrap();
    slow.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\nX-Slow: 1").unwrap();
    let answer = read_until_closed(&mut slow, Duration::from_secs(10));
    let elapsed = started.elapsed();
    assert!(answer.is_some(), "the half-sent request is still open after 10 s");
    assert!(elapsed < Duration::from_secs(5) && elapsed >= Duration::from_millis(900), "closed after {elapsed:?}");
    // Two connections held open fill the bound: a third is not served until one closes.
    let mut held: Vec<TcpStream> = (0..2).map(|_| TcpStream::connect(("127.0.0.1", port)).unwrap()).collect();
    std::thread::sleep(Duration::from_millis(200));
    let mut third = TcpStream::connect(("127.0.0.1", port)).unwrap();
    third.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n").unwrap();
    assert_eq!(read_until_closed(&mut third, Duration::from_millis(500)), None, "served past the bound");
    held.pop();
    let answer = read_until_closed(&mut third, Duration::from_secs(5)).expect("served once a place is free");
    assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
    drop(held);
    stop(server);
}

#[test]
fn timeouts_and_refusals_are_counted_and_logged_and_large_bodies_refused_at_once() {
    let root = &fixture().root;
    let dir = tempfile::tempdir().unwrap();
    let log_path = dir.path().join("server.log");
    let log = std::fs::File::create(&log_path).unwrap();
    let o = with(&["service.request_timeout=0.5"]);
    let (server, port) = spawn_server_with(&o, root, &["--log-format", "json"], log.into(), &[("RUST_LOG", "info")]);
    // A body that never comes: the request times out (503), and that answer is counted.
    let mut stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
    stream
        .write_all(b"POST /v1/safety/value HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\nContent-Length: 40\r\nx-request-id: slow-body-1\r\n\r\n{\"state\":")
        .unwrap();
    let answer = read_until_closed(&mut stream, Duration::from_secs(5)).expect("answered");
    assert!(answer.starts_with("HTTP/1.1 503"), "{answer}");
    // A Content-Length above the limit is refused before the body is waited for.
    let started = Instant::now();
    let mut stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
    stream
        .write_all(b"POST /v1/safety/value HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\nContent-Length: 999999999\r\n\r\n")
        .unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut first = [0u8; 4096];
    let n = stream.read(&mut first).expect("an answer before the 10 s request timeout");
    assert!(started.elapsed() < Duration::from_secs(2), "answered after {:?}", started.elapsed());
    let big = String::from_utf8_lossy(&first[..n]).into_owned()
        + &read_until_closed(&mut stream, Duration::from_millis(300)).unwrap_or_default();
    assert!(big.starts_with("HTTP/1.1 413") && big.contains("payload_too_large"), "{big}");
    let metrics = get(port, "/metrics");
    for want in [
        "cyclesafe_http_requests_total{method=\"POST\",route=\"/v1/safety/value\",status=\"503\"} 1",
        "cyclesafe_http_requests_total{method=\"POST\",route=\"/v1/safety/value\",status=\"413\"} 1",
    ] {
        assert!(metrics.contains(want), "{want}: {metrics}");
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    let text = loop {
        let text = std::fs::read_to_string(&log_path).unwrap();
        if text.contains("slow-body-1") || Instant::now() > deadline {
            break text;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    stop(server);
    let line = text.lines().find(|l| l.contains("slow-body-1")).unwrap_or_else(|| panic!("no access line: {text}"));
    let v: Value = serde_json::from_str(line).unwrap();
    assert_eq!(v["fields"]["status"], 503, "{v}");
}

#[test]
fn without_a_token_only_loopback_names_are_answered_and_request_ids_are_plain() {
    let root = &fixture().root;
    let (server, port) = spawn_server(&with(&["service.allowed_hosts=[\"cyclesafe.internal\"]"]), root);
    let ask = |host: &str, extra: &str| {
        http(port, &format!("GET /healthz HTTP/1.1\r\nHost: {host}\r\n{extra}Connection: close\r\n\r\n"))
    };
    for host in ["localhost", &format!("127.0.0.1:{port}"), "[::1]", "cyclesafe.internal"] {
        assert!(ask(host, "").starts_with("HTTP/1.1 200"), "{host}");
    }
    for host in ["evil.example", "evil.example:80", "10.1.2.3"] {
        let answer = ask(host, "");
        assert!(answer.starts_with("HTTP/1.1 403") && answer.contains("forbidden"), "{host}: {answer}");
    }
    // A plain id is echoed; a long or forged one is replaced by a fresh one.
    let id_of = |answer: &str| {
        answer
            .lines()
            .find_map(|l| l.strip_prefix("x-request-id: "))
            .map(|s| s.trim().to_owned())
            .unwrap_or_else(|| panic!("{answer}"))
    };
    assert_eq!(id_of(&ask("localhost", "x-request-id: probe-42\r\n")), "probe-42");
    for forged in ["x".repeat(3000), "a\" status=200 b".to_owned()] {
        let id = id_of(&ask("localhost", &format!("x-request-id: {forged}\r\n")));
        assert!(id != forged && uuid::Uuid::parse_str(&id).is_ok(), "{id}");
    }
    stop(server);
    // With a token every name is answered (the token guards the writes).
    let token = [("CYCLESAFE_TOKEN", "0123456789abcdef0123")];
    let (server, port) = spawn_server_with(&with(&[]), root, &[], std::process::Stdio::null(), &token);
    let answer = http(port, "GET /healthz HTTP/1.1\r\nHost: evil.example\r\nConnection: close\r\n\r\n");
    assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
    stop(server);
}

#[test]
fn a_short_token_is_refused_at_start() {
    for token in ["short", "                       "] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_cyclesafe"))
            .args(["--profile", "quick"])
            .args(overrides(&fixture().root).iter().flat_map(|o| ["--set".to_owned(), o.clone()]))
            .args(["serve", "--bind", "127.0.0.1:0"])
            .env("CYCLESAFE_TOKEN", token)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains("CYCLESAFE_TOKEN"), "{err}");
    }
}

async fn call(app: &axum::Router, method: &str, uri: &str, body: &str) -> (StatusCode, Value, axum::http::HeaderMap) {
    common::call_json(app, method, uri, body).await
}

#[tokio::test]
async fn bodies_are_objects_job_ids_uuids_and_the_queue_bounded() {
    let store = tempfile::tempdir().unwrap();
    let mut o = with(&["service.max_queued_jobs=2"]);
    o[1] = format!("store.path={:?}", store.path().join("s.sqlite").display().to_string());
    let config = Config::load(Some("quick"), None, &o).unwrap();
    let app = service::router(Arc::new(AppState::load(config).await.unwrap()));
    // The sequence form of a struct is not a body: 422, and nothing is created.
    for (uri, body) in [("/v1/jobs", r#"["evaluate"]"#), ("/v1/safety/value", "[[10, -3, 1.5]]"), ("/v1/jobs", "42")] {
        let (s, v, _) = call(&app, "POST", uri, body).await;
        assert_eq!((s, v["code"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("invalid_body")), "{body}: {v}");
    }
    let (s, v, _) = call(&app, "POST", "/v1/jobs", "not json").await;
    assert_eq!((s, v["code"].as_str()), (StatusCode::BAD_REQUEST, Some("malformed_json")), "{v}");
    let (_, page, _) = call(&app, "GET", "/v1/jobs", "").await;
    assert_eq!(page["total"], 0, "{page}");
    // Two evaluations queue; the third waits for room (429 with Retry-After).
    let mut ids = Vec::new();
    for _ in 0..2 {
        let (s, v, _) = call(&app, "POST", "/v1/jobs", r#"{"kind": "evaluate"}"#).await;
        assert_eq!(s, StatusCode::ACCEPTED, "{v}");
        ids.push(v["id"].as_str().unwrap().to_owned());
    }
    let (s, v, headers) = call(&app, "POST", "/v1/jobs", r#"{"kind": "evaluate"}"#).await;
    assert_eq!((s, v["code"].as_str()), (StatusCode::TOO_MANY_REQUESTS, Some("overloaded")), "{v}");
    assert!(headers.contains_key("retry-after") && v["detail"].as_str().unwrap().contains("max_queued_jobs"), "{v}");
    // A malformed id is a bad path; an upper-case UUID finds its job.
    let (s, v, _) = call(&app, "GET", "/v1/jobs/nope", "").await;
    assert_eq!((s, v["code"].as_str()), (StatusCode::BAD_REQUEST, Some("invalid_path")), "{v}");
    let (s, v, _) = call(&app, "GET", &format!("/v1/jobs/{}", ids[0].to_uppercase()), "").await;
    assert_eq!((s, v["id"].as_str()), (StatusCode::OK, Some(ids[0].as_str())), "{v}");
    let (s, _, _) = call(&app, "GET", &format!("/v1/jobs/{}", uuid::Uuid::new_v4()), "").await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    // Canceling one makes room.
    let (s, _, _) = call(&app, "POST", &format!("/v1/jobs/{}/cancel", ids[1].to_uppercase()), "").await;
    assert_eq!(s, StatusCode::ACCEPTED);
    let (s, _, _) = call(&app, "POST", "/v1/jobs", r#"{"kind": "evaluate"}"#).await;
    assert_eq!(s, StatusCode::ACCEPTED);
}

#[tokio::test]
async fn a_filtered_recommendation_says_when_its_prediction_lay_off_the_grid() {
    let app = service::router(Arc::new(AppState::load(common::config()).await.unwrap()));
    let far = r#"{"policy": "ours", "filter": true, "observation": {"dx": 500, "dv": -3, "dy": 0.4, "speed": 11, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 600}}"#;
    let (s, v, _) = call(&app, "POST", "/v1/actions/recommend", far).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["predicted_rule"], "extrapolated", "{v}");
    assert_eq!(v["action_rule"], "extrapolated", "{v}");
    let near = far.replace("\"dx\": 500", "\"dx\": 12").replace("600", "60");
    let (_, v, _) = call(&app, "POST", "/v1/actions/recommend", &near).await;
    assert_eq!(v["predicted_rule"], "interpolated", "{v}");
}
