//! A job's results are whole (docs/architecture.md, "Jobs"): the evaluation of a sweep over
//! two configurations answers both configurations' runs, each named, from
//! `GET /v1/jobs/{id}/results`, on a real server that runs the sweep and the evaluation.

use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::{fixture, get, http, overrides, spawn_server, stop};

/// `POST /v1/jobs` with `job`: the new job's id.
fn submit(port: u16, job: &str) -> String {
    let req = format!(
        "POST /v1/jobs HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{job}",
        job.len()
    );
    let resp = http(port, &req);
    assert!(resp.starts_with("HTTP/1.1 202"), "{resp}");
    body(&resp)["id"].as_str().unwrap().to_owned()
}

fn body(resp: &str) -> Value {
    serde_json::from_str(resp.split("\r\n\r\n").nth(1).unwrap_or("")).unwrap_or(Value::Null)
}

/// Waits for job `id` to succeed (within three minutes), failing on any other end.
fn succeeded(port: u16, id: &str) {
    let deadline = Instant::now() + Duration::from_secs(180);
    loop {
        let job = body(&get(port, &format!("/v1/jobs/{id}")));
        match job["status"].as_str() {
            Some("succeeded") => return,
            Some("failed" | "canceled") => panic!("job {id} ended: {job}"),
            _ => assert!(Instant::now() < deadline, "job {id} still {job}"),
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn the_results_of_a_sweeps_evaluation_hold_every_configuration() {
    let root = &fixture().root;
    let (server, port) = spawn_server(&overrides(root), root);
    let sweep = submit(
        port,
        r#"{"kind": "sweep", "policies": ["fisac19"], "seeds": [1], "configurations": {"base": {}, "patient": {"dqn.gamma": 0.95}}}"#,
    );
    succeeded(port, &sweep);
    let evaluation = submit(port, &format!(r#"{{"kind": "evaluate", "sweep": "{sweep}"}}"#));
    succeeded(port, &evaluation);
    let results = body(&get(port, &format!("/v1/jobs/{evaluation}/results")));
    let configurations = results["configurations"].as_array().unwrap_or_else(|| panic!("{results}"));
    let names: Vec<&str> = configurations.iter().map(|c| c["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["base", "patient"], "{results}");
    let runs: Vec<i64> = configurations.iter().map(|c| c["run_id"].as_i64().unwrap()).collect();
    assert_ne!(runs[0], runs[1], "a stored run per configuration");
    assert_eq!(configurations[1]["set"]["dqn.gamma"], 0.95);
    for c in configurations {
        // Each is its own stored run, whole: the Table I and rows the run's page answers.
        let run = body(&get(port, &format!("/v1/evaluations/{}", c["run_id"])));
        assert_eq!((&c["summary"], &c["rows"]), (&run["summary"], &run["rows"]), "{}", c["name"]);
        // Each holds its own Table I with the sweep's one fisac19 run, and its rows.
        let table = &c["summary"]["tables"][0]["rows"];
        let fisac19 = table.as_array().unwrap().iter().find(|r| r["policy"] == "fisac19").unwrap();
        assert_eq!(fisac19["seeds"], 1, "{c}");
        assert!(!c["rows"].as_array().unwrap().is_empty(), "{c}");
    }
    // The top-level run is the first configuration's, and says so.
    assert_eq!((results["run_id"].as_i64(), results["configuration"].as_str()), (Some(runs[0]), Some("base")));
    stop(server);
}
