//! What users hand the server to open, run or queue crosses a trust boundary
//! (docs/security.md). Each test reproduces what a probe of an attacker and of a careless user
//! once did, and checks what happens now:
//!
//! 1. a request naming the store made the server open and close it, which dropped SQLite's
//!    locks: the locks now survive every such request;
//! 2. a job too big for memory took the server down, and on SQLite ran again after every
//!    restart: it is refused at admission, and a job whose process keeps dying fails after its
//!    attempts while the server goes on;
//! 3. users' models read external data relative to the working directory: refused, with the
//!    path as the user gave it;
//! 4. users' models ran without bounds: only MLP operators are accepted, and the probe runs in
//!    a child process bounded in memory and time;
//! 5. and 6. poisoned and junk imports (in `tests/data.rs`);
//! 7. writes from other sites' pages were accepted without a token: refused;
//! 8. CSV input was unbounded: lines are bounded, echoes cut, duplicate columns refused;
//! 9. the Host check failed open for hosts that are not plain names: it fails closed.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use onnx_protobuf::{Message, ModelProto, NodeProto, StringStringEntryProto, tensor_proto};
use serde_json::{Value, json};

mod common;
use common::{fixture, http, overrides, spawn_server};

fn with(extra: &[&str]) -> Vec<String> {
    let mut o = overrides(&fixture().root);
    o.extend(extra.iter().map(|s| s.to_string()));
    o
}

/// A request with `headers` and a JSON `body`; the status and the body as JSON.
fn send(port: u16, method: &str, path: &str, headers: &[(&str, &str)], body: &str) -> (u16, Value) {
    let mut request = format!("{method} {path} HTTP/1.1\r\nConnection: close\r\nContent-Length: {}\r\n", body.len());
    if !headers.iter().any(|(k, _)| k.eq_ignore_ascii_case("host")) {
        request.push_str("Host: localhost\r\n");
    }
    for (k, v) in headers {
        request.push_str(&format!("{k}: {v}\r\n"));
    }
    if !body.is_empty() {
        request.push_str("Content-Type: application/json\r\n");
    }
    request.push_str("\r\n");
    request.push_str(body);
    parse(&http(port, &request))
}

fn parse(answer: &str) -> (u16, Value) {
    let status = answer.split_whitespace().nth(1).and_then(|s| s.parse().ok()).unwrap_or(0);
    let body = answer.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    (status, serde_json::from_str(body).unwrap_or(Value::String(body.to_owned())))
}

/// Waits until job `id` has ended; its last state.
fn wait_for_job(port: u16, id: &str, within: Duration) -> Value {
    let started = Instant::now();
    loop {
        let (_, job) = send(port, "GET", &format!("/v1/jobs/{id}"), &[], "");
        if matches!(job["status"].as_str(), Some("succeeded" | "failed" | "canceled")) {
            return job;
        }
        assert!(started.elapsed() < within, "job {id} still {job} after {within:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The process holding a POSIX lock that conflicts with a write lock over the whole file, as
/// `fcntl(F_GETLK)` tells another process (this one holds none).
fn lock_holder(path: &Path) -> Option<i32> {
    use std::os::fd::AsRawFd as _;
    let file = std::fs::OpenOptions::new().read(true).write(true).open(path).unwrap();
    // SAFETY: a zeroed flock is a valid argument, and fcntl(F_GETLK) only writes into it.
    let mut lock: libc::flock = unsafe { std::mem::zeroed() };
    lock.l_type = libc::F_WRLCK as libc::c_short;
    lock.l_whence = libc::SEEK_SET as libc::c_short;
    assert_eq!(unsafe { libc::fcntl(file.as_raw_fd(), libc::F_GETLK, &mut lock) }, 0);
    // (This process opened and closes the file: it held no lock, so it drops none.)
    (lock.l_type != libc::F_UNLCK as libc::c_short).then_some(lock.l_pid)
}

/// A one-layer policy `scores = x W^T + b`, `inputs` wide, as the project exports it.
fn policy_bytes(inputs: usize, hidden: Option<usize>) -> Vec<u8> {
    use cyclesafe::onnx::{Activation, DenseLayer, export_mlp};
    let dense = |i: usize, o: usize, activation| DenseLayer {
        weight: (0..i * o).map(|k| 0.01 * ((k % 7) as f32 - 3.0)).collect(),
        bias: vec![0.0; o],
        inputs: i,
        outputs: o,
        activation,
    };
    let layers = match hidden {
        None => vec![dense(inputs, 35, Activation::Identity)],
        Some(h) => vec![dense(inputs, h, Activation::Relu), dense(h, 35, Activation::Identity)],
    };
    export_mlp(&layers, "observation", "scores", "test")
}

fn edited(bytes: &[u8], edit: impl FnOnce(&mut ModelProto)) -> Vec<u8> {
    let mut m = ModelProto::parse_from_bytes(bytes).unwrap();
    edit(&mut m);
    m.write_to_bytes().unwrap()
}

/// A store of this test's own, holding the fixture's events (the same generator and seed),
/// with the fixture's artifacts: a server on it runs the jobs submitted to it, no other.
fn own_store() -> (tempfile::TempDir, Vec<String>) {
    let own = tempfile::tempdir().unwrap();
    let mut o = overrides(&fixture().root);
    o[1] = format!("store.path={:?}", own.path().join("store.sqlite").display().to_string());
    let mut args = vec!["--profile".to_owned(), "quick".to_owned()];
    for x in &o {
        args.extend(["--set".to_owned(), x.clone()]);
    }
    args.extend(["data".into(), "ensure".into()]);
    let out = Command::new(env!("CARGO_BIN_EXE_cyclesafe")).args(&args).current_dir(own.path()).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    (own, o)
}

fn submit(port: u16, job: &Value) -> (u16, Value) {
    send(port, "POST", "/v1/jobs", &[], &job.to_string())
}

#[test]
fn requests_that_name_the_store_leave_its_locks_held() {
    // A store of its own, which no other test's server holds, in an import root (as the
    // default root once was: the store's own folder) so that requests reach the store's files
    // and only the guard on opening them stands between.
    let own = tempfile::tempdir().unwrap();
    let root = own.path();
    let mut o = overrides(&fixture().root);
    o[1] = format!("store.path={:?}", root.join("store.sqlite").display().to_string());
    o.push(format!("service.import_roots=[{:?}]", root.display().to_string()));
    let (server, port) = spawn_server(&o, root);
    let pid = i32::try_from(server.0.as_ref().unwrap().id()).unwrap();
    let (db, shm) = (root.join("store.sqlite"), root.join("store.sqlite-shm"));
    // The store in WAL mode: the server holds locks on the database and its shared memory.
    assert_eq!(lock_holder(&db), Some(pid), "the server holds the database's lock");
    assert_eq!(lock_holder(&shm), Some(pid), "the server holds the shared memory's lock");
    let links = root.join("store-links");
    std::fs::create_dir_all(&links).unwrap();
    for (name, target) in
        [("store.onnx", "store.sqlite"), ("wal.onnx", "store.sqlite-wal"), ("shm.onnx", "store.sqlite-shm")]
    {
        std::os::unix::fs::symlink(root.join(target), links.join(name)).unwrap();
    }
    for given in [
        "store-links/store.onnx",
        "store-links/wal.onnx",
        "store-links/shm.onnx",
        "store.sqlite",
        "store.sqlite-wal",
        "store.sqlite-shm",
        &db.display().to_string(),
    ] {
        let (status, v) = submit(port, &json!({"kind": "evaluate", "policies": {"mine": given}}));
        assert_eq!(status, 404, "{given}: {v}");
        assert!(!v["detail"].as_str().unwrap().contains(&root.display().to_string()), "{v}");
    }
    // Import jobs find the tables, below the root, and refuse to open them: a folder whose
    // DataFrontTargets is each of the store's files in turn.
    for target in ["store.sqlite", "store.sqlite-wal", "store.sqlite-shm"] {
        let folder = root.join(format!("tables-{target}"));
        std::fs::create_dir_all(&folder).unwrap();
        std::os::unix::fs::symlink(root.join(target), folder.join("DataFrontTargets.csv")).unwrap();
        for table in ["DataWsu.csv", "DataLane.csv"] {
            std::fs::write(folder.join(table), "Device,Trip,Time\n").unwrap();
        }
        let (status, job) = submit(port, &json!({"kind": "import-spmd", "dir": folder}));
        assert_eq!(status, 202, "{job}");
        let done = wait_for_job(port, job["id"].as_str().unwrap(), Duration::from_secs(30));
        assert_eq!(done["status"], "failed", "{done}");
        assert!(done["message"].as_str().unwrap().contains("no file there"), "{target}: {done}");
    }
    // The locks are where they were: nothing this process did dropped them.
    assert_eq!(lock_holder(&db), Some(pid), "the database's lock survived");
    assert_eq!(lock_holder(&shm), Some(pid), "the shared memory's lock survived");
    common::stop(server);
}

#[test]
fn a_job_past_the_memory_budget_is_refused_and_one_that_keeps_dying_fails_after_its_attempts() {
    let (own, o) = own_store();
    let (server, port) = spawn_server(&o, own.path());
    // 1025 x 61 x 65 x 31 nodes: the solver's buffers alone take about 5 GB.
    let huge = json!({"kind": "solve-value", "function": "nominal", "configuration": {"name": "huge", "set": {
        "reachability.speed.grid.dx": {"min": -20.0, "max": 40.0, "nodes": 1025},
        "reachability.speed.grid.vc": {"min": 0.0, "max": 15.0, "nodes": 61},
        "reachability.speed.grid.dy": {"min": -4.0, "max": 4.0, "nodes": 65},
        "reachability.speed.grid.v": {"min": 0.0, "max": 30.0, "nodes": 31},
    }}});
    let (status, v) = submit(port, &huge);
    assert_eq!((status, v["field"].as_str()), (422, Some("configuration")), "{v}");
    assert!(v["detail"].as_str().unwrap().contains("service.job_memory_mib"), "{v}");
    // A replay buffer of 10^9 transitions is refused the same way.
    let replay = json!({"kind": "train-policy", "policy": "fisac19", "seed": 5,
        "configuration": {"name": "replay", "set": {"dqn.replay_capacity": 1_000_000_000}}});
    let (status, v) = submit(port, &replay);
    assert_eq!(status, 422, "{v}");
    // A request cannot raise the budget, nor point a job at another store.
    for key in ["service.job_memory_mib", "store.url", "artifacts.dir"] {
        let set =
            json!({"kind": "solve-value", "function": "nominal", "configuration": {"name": "x", "set": {key: 1}}});
        let (status, v) = submit(port, &set);
        assert_eq!(status, 422, "{key}: {v}");
        assert!(v["detail"].as_str().unwrap().contains("model's sections only"), "{v}");
    }
    // A long training run (no plateau ends it), whose child this test kills three times.
    let long = json!({"kind": "train-policy", "policy": "fisac19", "seed": 77, "budget": 100_000_000,
        "configuration": {"name": "long", "set": {"dqn.patience": 100_000}}});
    let (status, job) = submit(port, &long);
    assert_eq!(status, 202, "{job}");
    let id = job["id"].as_str().unwrap().to_owned();
    let server_pid = server.0.as_ref().unwrap().id();
    let mut killed = Vec::new();
    for _ in 1..=3 {
        let child = wait_for_child(server_pid, "job-child", &killed, Duration::from_secs(60));
        // SAFETY: kill(2) on a child process of the server, which exists.
        assert_eq!(unsafe { libc::kill(child, libc::SIGKILL) }, 0);
        killed.push(child);
    }
    let done = wait_for_job(port, &id, Duration::from_secs(60));
    assert_eq!((&done["status"], &done["attempts"]), (&json!("failed"), &json!(3)), "{done}");
    let message = done["message"].as_str().unwrap();
    assert!(message.contains("given up after 3 attempts") && message.contains("signal: 9"), "{message}");
    // The server went on throughout.
    assert_eq!(send(port, "GET", "/healthz", &[], "").0, 200);
    common::stop(server);
}

fn pid_alive(pid: i32) -> bool {
    // A zombie (killed, not yet reaped) counts as gone.
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| !s.contains(") Z "))
}

/// The pid of a child of `parent` whose command line holds `word`, none of `before`, once
/// there is one.
fn wait_for_child(parent: u32, word: &str, before: &[i32], within: Duration) -> i32 {
    let started = Instant::now();
    loop {
        for entry in std::fs::read_dir("/proc").unwrap().flatten() {
            let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else { continue };
            let stat = std::fs::read_to_string(entry.path().join("stat")).unwrap_or_default();
            // pid (comm) state ppid ...
            let ppid = stat.rsplit_once(") ").and_then(|(_, rest)| rest.split_whitespace().nth(1)?.parse::<u32>().ok());
            let cmdline = std::fs::read(entry.path().join("cmdline")).unwrap_or_default();
            let fits = ppid == Some(parent) && String::from_utf8_lossy(&cmdline).contains(word);
            if fits && !before.contains(&pid) && pid_alive(pid) {
                return pid;
            }
        }
        assert!(started.elapsed() < within, "no `{word}` child of {parent} within {within:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn users_models_that_read_files_loop_or_allocate_are_refused_and_probes_are_bounded() {
    let (own, mut o) = own_store();
    let root = own.path();
    o.push("service.policy_probe.memory_mib=16".into());
    let (server, port) = spawn_server(&o, root);
    let dir = root.join("imports/models");
    std::fs::create_dir_all(&dir).unwrap();
    let good = policy_bytes(7, None);
    let external = edited(&good, |m| {
        let t = &mut m.graph.as_mut().unwrap().initializer[0];
        t.float_data.clear();
        t.data_location = protobuf::EnumOrUnknown::new(tensor_proto::DataLocation::EXTERNAL);
        let mut e = StringStringEntryProto::new();
        (e.key, e.value) = ("location".into(), "config/default.toml".into());
        t.external_data.push(e);
    });
    let op = |name: &str| {
        edited(&good, |m| {
            let graph = m.graph.as_mut().unwrap();
            let mut n = NodeProto::new();
            n.op_type = name.into();
            n.input = vec!["scores".into()];
            n.output = vec!["more".into()];
            graph.node.push(n);
            graph.output[0].name = "more".into();
        })
    };
    for (file, bytes, says) in [
        ("external.onnx", external, "external data is not accepted"),
        ("loop.onnx", op("Loop"), "operator Loop is not accepted"),
        ("tile.onnx", op("Tile"), "operator Tile is not accepted"),
    ] {
        std::fs::write(dir.join(file), &bytes).unwrap();
        let given = format!("models/{file}");
        let (status, v) = submit(port, &json!({"kind": "evaluate", "policies": {"mine": given}}));
        assert_eq!(status, 422, "{file}: {v}");
        let detail = v["detail"].as_str().unwrap();
        assert!(detail.contains(says) && detail.contains(&given), "{file}: {detail}");
    }
    // A missing file is named as given, never by the server's absolute path.
    let (status, v) = submit(port, &json!({"kind": "evaluate", "policies": {"mine": "models/absent.onnx"}}));
    assert_eq!(status, 404, "{v}");
    assert!(!v["detail"].as_str().unwrap().contains(&root.display().to_string()), "{v}");
    // 5 M weights (21 MB) are refused from the file alone: what a row costs is bounded.
    std::fs::write(dir.join("huge.onnx"), policy_bytes(7, Some(125_000))).unwrap();
    let (status, v) = submit(port, &json!({"kind": "evaluate", "policies": {"huge": "models/huge.onnx"}}));
    assert_eq!(status, 422, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("weights; at most 4194304"), "{v}");
    // A plain MLP of 2.75 M weights (11 MB) passes the static checks; its probe needs more than
    // the 16 MiB the probe may have here, and fails the job, not the server.
    std::fs::write(dir.join("heavy.onnx"), policy_bytes(7, Some(65_536))).unwrap();
    let (status, job) = submit(port, &json!({"kind": "evaluate", "policies": {"heavy": "models/heavy.onnx"}}));
    assert_eq!(status, 202, "{job}");
    let done = wait_for_job(port, job["id"].as_str().unwrap(), Duration::from_secs(120));
    assert_eq!(done["status"], "failed", "{done}");
    assert!(
        done["message"]
            .as_str()
            .unwrap()
            .contains("more memory than its limit of 16 MiB (service.policy_probe.memory_mib)"),
        "{done}"
    );
    assert_eq!(send(port, "GET", "/healthz", &[], "").0, 200);
    common::stop(server);
}

#[test]
fn writes_from_other_sites_pages_are_refused_and_hosts_fail_closed() {
    let root = &fixture().root;
    let (server, port) = spawn_server(&with(&[]), root);
    let reload = |headers: &[(&str, &str)]| send(port, "POST", "/v1/artifacts/reload", headers, "").0;
    for headers in [
        &[("Origin", "http://evil.example")][..],
        &[("Origin", "null")][..],
        &[("Sec-Fetch-Site", "cross-site")][..],
        &[("Origin", "http://localhost:9")][..],
    ] {
        assert_eq!(reload(headers), 403, "{headers:?}");
    }
    // curl sends neither header; the dashboard sends its own origin.
    assert_ne!(reload(&[]), 403);
    let own = format!("http://localhost:{port}");
    assert_ne!(
        reload(&[("Host", &format!("localhost:{port}")), ("Origin", &own), ("Sec-Fetch-Site", "same-origin")]),
        403
    );
    // Jobs too.
    let (status, _) = send(port, "POST", "/v1/jobs", &[("Origin", "http://evil.example")], r#"{"kind": "evaluate"}"#);
    assert_eq!(status, 403);
    // Hosts that are not plain names fail closed.
    for host in ["evil.example#.localhost", "evil.example/.localhost", "x y.localhost"] {
        assert_eq!(send(port, "GET", "/healthz", &[("Host", host)], "").0, 403, "{host}");
    }
    let mut stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
    stream.write_all(b"GET /healthz HTTP/1.1\r\nHost: \xe2\x98\x83.localhost\r\nConnection: close\r\n\r\n").unwrap();
    let mut answer = Vec::new();
    stream.read_to_end(&mut answer).unwrap();
    assert_eq!(parse(&String::from_utf8_lossy(&answer)).0, 403, "a Host that is not ASCII");
    common::stop(server);
}

#[test]
fn csv_input_is_bounded_its_echoes_cut_and_duplicate_columns_refused() {
    let root = &fixture().root;
    let dir = tempfile::tempdir().unwrap();
    let value = |csv: &Path| {
        let mut args = vec!["--profile".to_owned(), "quick".to_owned()];
        for o in overrides(root) {
            args.extend(["--set".to_owned(), o]);
        }
        args.extend(["value".into(), "--csv".into(), csv.display().to_string()]);
        Command::new(env!("CARGO_BIN_EXE_cyclesafe")).args(&args).current_dir(root).output().unwrap()
    };
    // A 4 MiB header line.
    let long = dir.path().join("long.csv");
    std::fs::write(&long, format!("dx,dv,dy,{}\n1,2,3,4\n", "x".repeat(4 << 20))).unwrap();
    let out = value(&long);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("longer than 1048576 bytes") && err.len() < 2000, "{}", &err[..err.len().min(3000)]);
    // A field of 1 000 characters is echoed cut.
    let wide = dir.path().join("wide.csv");
    std::fs::write(&wide, format!("dx,dv,dy\n{},2,3\n", "y".repeat(1000))).unwrap();
    let out = value(&wide);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("is not a number") && err.len() < 1000, "{err}");
    // A quoted field cannot carry a record past the line bound.
    let quoted = dir.path().join("quoted.csv");
    std::fs::write(&quoted, format!("dx,dv,dy\n\"1{}\",2,3\n", "\n5".repeat(600_000))).unwrap();
    let out = value(&quoted);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.len() < 1000, "{}", &err[..err.len().min(2000)]);
    // Quotes around plain fields are fine.
    let plain = dir.path().join("plain.csv");
    std::fs::write(&plain, "\"dx\",\"dv\",\"dy\",\"speed\"\n\"12\",\"-3\",\"1.5\",\"8\"\n").unwrap();
    assert!(value(&plain).status.success(), "{}", String::from_utf8_lossy(&value(&plain).stderr));
    let twice = dir.path().join("twice.csv");
    std::fs::write(&twice, "dx,DX,dv,dy\n1,5,2,3\n").unwrap();
    let out = value(&twice);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("names the column dx more than once"), "{err}");
}

#[tokio::test]
async fn a_job_that_kept_killing_its_process_is_failed_not_queued_again_on_sqlite() {
    use cyclesafe::app::jobs::JobSpec;
    use cyclesafe::app::jobs::import::ImportSpmd;
    use cyclesafe::jobs::{Claimant, JobState, MAX_ATTEMPTS};
    use cyclesafe::store::{Store, StoreUrl, jobs};
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(&StoreUrl::Sqlite(dir.path().join("s.sqlite"))).await.unwrap();
    let spec = JobSpec::from(ImportSpmd { dir: "x".into() });
    let fatal = common::enqueue(&store, &spec, None).await;
    // Queued later (jobs are claimed oldest first).
    tokio::time::sleep(Duration::from_millis(20)).await;
    let fresh = common::enqueue(&store, &spec, None).await;
    let names = cyclesafe::app::jobs::KIND_NAMES;
    let claimant = Claimant { replica: "dies", artifact_set: "", lease_s: 600.0, kinds: names, known: names };
    // The first job's process dies at every claim (a restart queues it again), until it has
    // had its attempts; the second job is not held back by it.
    for attempt in 1..=MAX_ATTEMPTS {
        let claimed = jobs::claim_next(&store, claimant).await.unwrap().unwrap();
        assert_eq!((claimed.id.as_str(), claimed.attempts), (fatal.as_str(), attempt));
        jobs::requeue_interrupted(&store).await.unwrap();
        let after = jobs::get(&store, &fatal).await.unwrap().unwrap();
        if attempt < MAX_ATTEMPTS {
            assert_eq!(after.state, JobState::Enqueued, "attempt {attempt}: {after:?}");
        } else {
            assert_eq!(after.state, JobState::Failed, "{after:?}");
            assert!(after.message.unwrap().contains("given up: its process stopped while running it 3 times"));
        }
    }
    let claimed = jobs::claim_next(&store, claimant).await.unwrap().unwrap();
    assert_eq!(claimed.id, fresh);
    jobs::requeue_interrupted(&store).await.unwrap();
    assert_eq!(jobs::get(&store, &fresh).await.unwrap().unwrap().state, JobState::Enqueued);
}
