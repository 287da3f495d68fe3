//! The store on a real PostgreSQL: the same store API as on SQLite, replicas sharing one
//! database, jobs taken over when a replica dies, imports all-or-nothing under kill -9.
//!
//! They need a server: `CYCLESAFE_TEST_POSTGRES_URL` (a database the tests may create
//! databases from), which `scripts/test.sh` and `scripts/with-postgres.sh` set to a
//! throwaway cluster on loopback. Without it these tests fail and say so.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use cyclesafe::app::jobs::import::ImportSpmd;
use cyclesafe::app::jobs::{JobSpec, KIND_NAMES};
use cyclesafe::data::event::CyclistEvent;
use cyclesafe::data::spmd::read_spmd_dir;
use cyclesafe::data::synthetic;
use cyclesafe::jobs::{Claimant, JobState, Standing};
use cyclesafe::store::events::{self, ImportOutcome, NewDataset, SplitSettings};
use cyclesafe::store::jobs;
use cyclesafe::store::splits::Split;
use cyclesafe::store::{Store, StoreUrl};
use serde_json::Value;
use sqlx::migrate::MigrateDatabase;

/// The server's URL, or a failure that says how to get one.
fn server_url() -> String {
    std::env::var("CYCLESAFE_TEST_POSTGRES_URL").unwrap_or_else(|_| {
        panic!(
            "CYCLESAFE_TEST_POSTGRES_URL is not set: run the tests through `bash scripts/test.sh` or \
             `bash scripts/with-postgres.sh cargo test`, which start a throwaway PostgreSQL on loopback"
        )
    })
}

/// A fresh, empty database on the test server; its URL.
async fn fresh_database(name: &str) -> String {
    sqlx::any::install_default_drivers();
    let mut url = url::Url::parse(&server_url()).unwrap();
    let db = format!("{name}_{}", uuid::Uuid::new_v4().simple());
    url.set_path(&db);
    let url = url.to_string();
    sqlx::Any::create_database(&url).await.unwrap();
    url
}

fn config() -> cyclesafe::config::Config {
    cyclesafe::config::Config::quick()
}

fn split() -> SplitSettings {
    SplitSettings { seed: 5, test_events: 10, validation_fraction: 0.2, scenes: config().data.scenes }
}

/// What a sequence of store calls answers, as text that must be the same on both backends.
async fn exercise(store: &Store, tables: &Path) -> Vec<String> {
    let mut seen = Vec::new();
    let (found, report) =
        read_spmd_dir(tables, &config().data, &cyclesafe::data::spmd::plain_open, &|_, _, _, _| {}).unwrap();
    let dataset = NewDataset::from_report("synthetic", tables, &report, serde_json::json!({"n": 1}));
    let first = events::import(store, &dataset, &found, split()).await.unwrap();
    let ImportOutcome::Imported { inserted, duplicates, .. } = first else { panic!("{first:?}") };
    assert_eq!((inserted, duplicates), (found.len(), 0));
    let again = events::import(store, &dataset, &found, split()).await.unwrap();
    assert!(matches!(again, ImportOutcome::AlreadyImported { .. }), "{again:?}");
    seen.push(format!("events {}", events::count(store).await.unwrap()));
    seen.push(format!("fingerprint {}", events::current_fingerprint(store).await.unwrap()));
    for s in [Split::Train, Split::Validation, Split::Test] {
        let loaded = events::load_split(store, s).await.unwrap();
        let samples: usize = loaded.iter().map(|e| e.event.samples.len()).sum();
        seen.push(format!("{} {} events {samples} samples", s.as_str(), loaded.len()));
        // Every kept event comes back with its samples as imported, bit for bit.
        for e in &loaded {
            let key = |f: &CyclistEvent| (f.trip, f.obstacle_id, f.start_time_cs);
            let original = found.iter().find(|f| key(f) == key(&e.event));
            assert_eq!(Some(&e.event), original, "event {} round-trips", e.id);
        }
    }
    // Scenes: each event's scene holds it, and a scene's events share one split.
    let mut scenes = std::collections::BTreeMap::new();
    for s in [Split::Train, Split::Validation, Split::Test] {
        for e in events::load_split(store, s).await.unwrap() {
            let id = e.scene.expect("imported with scenes");
            let scene = events::scene(store, id).await.unwrap().unwrap();
            assert!(scene.events.contains(&e.id));
            assert_eq!(*scenes.entry(id).or_insert(s), s, "scene {id} lies in one split");
        }
    }
    let stats = cyclesafe::store::stats::stats(store).await.unwrap();
    seen.push(format!("scenes {} {:?}", scenes.len(), stats.scenes));
    let (total, page) = events::list(store, Some(Split::Test), 3, 1).await.unwrap();
    seen.push(format!("test page {total} {:?}", page.iter().map(|e| (e.trip, e.start_time_cs)).collect::<Vec<_>>()));
    let stats = cyclesafe::store::stats::stats(store).await.unwrap();
    seen.push(format!("splits {:?} status {:?}", stats.per_split, stats.by_status));
    // Jobs: create, claim under a lease, renew, cancel across callers, finish.
    let a = Claimant { replica: "a", artifact_set: "set-1", lease_s: 60.0, kinds: KIND_NAMES, known: KIND_NAMES };
    let b = Claimant { replica: "b", artifact_set: "set-2", lease_s: 60.0, kinds: KIND_NAMES, known: KIND_NAMES };
    let for_set_1 = enqueue(store, &JobSpec::from(cyclesafe::app::jobs::evaluate::Evaluate::default()), Some("set-1"))
        .await
        .unwrap();
    if store.backend() == cyclesafe::store::Backend::Postgres {
        // Replicas of a shared store take only their set's jobs; SQLite's one process takes all.
        assert!(jobs::claim_next(store, b).await.unwrap().is_none(), "a job for set-1 is not taken by set-2");
    }
    let claimed = jobs::claim_next(store, a).await.unwrap().unwrap();
    assert_eq!((claimed.id.as_str(), claimed.replica.as_deref(), claimed.attempts), (for_set_1.as_str(), Some("a"), 1));
    assert_eq!(jobs::renew(store, &for_set_1, a, Some((0.5, "half"))).await.unwrap(), Standing::Held);
    assert_eq!(jobs::renew(store, &for_set_1, b, None).await.unwrap(), Standing::Lost, "b does not hold it");
    jobs::request_cancel(store, &for_set_1).await.unwrap();
    assert_eq!(jobs::renew(store, &for_set_1, a, None).await.unwrap(), Standing::CancelRequested);
    assert!(!jobs::finish(store, &for_set_1, "b", JobState::Failed, "not mine", None).await.unwrap());
    assert!(jobs::finish(store, &for_set_1, "a", JobState::Canceled, "stopped", None).await.unwrap());
    let done = jobs::get(store, &for_set_1).await.unwrap().unwrap();
    seen.push(format!("job {:?} {:?} {} {:?}", done.state, done.message, done.progress, done.replica));
    // An expired lease: another replica takes the job over.
    let short = Claimant { replica: "c", artifact_set: "set-2", lease_s: 0.3, kinds: KIND_NAMES, known: KIND_NAMES };
    let any = enqueue(store, &JobSpec::from(ImportSpmd { dir: "/nowhere".into() }), None).await.unwrap();
    assert_eq!(jobs::claim_next(store, short).await.unwrap().unwrap().id, any);
    assert!(jobs::claim_next(store, b).await.unwrap().is_none(), "held under a live lease");
    tokio::time::sleep(Duration::from_millis(600)).await;
    let taken = jobs::claim_next(store, b).await.unwrap().unwrap();
    assert_eq!((taken.id.as_str(), taken.replica.as_deref(), taken.attempts), (any.as_str(), Some("b"), 2));
    assert_eq!(jobs::renew(store, &any, short, None).await.unwrap(), Standing::Lost, "the first holder lost it");
    // A job whose replicas keep dying is failed after MAX_ATTEMPTS claims, not handed on.
    let doomed = enqueue(store, &JobSpec::from(ImportSpmd { dir: "/crashes".into() }), None).await.unwrap();
    for attempt in 1..=cyclesafe::jobs::MAX_ATTEMPTS {
        let job = jobs::claim_next(store, short).await.unwrap().unwrap();
        assert_eq!((job.id.as_str(), job.attempts), (doomed.as_str(), attempt));
        tokio::time::sleep(Duration::from_millis(400)).await;
    }
    assert!(jobs::claim_next(store, b).await.unwrap().is_none(), "not claimed a fourth time");
    let failed = jobs::get(store, &doomed).await.unwrap().unwrap();
    assert_eq!(failed.state, JobState::Failed);
    assert!(failed.message.unwrap().contains("3 times"));
    // Canceling a job whose replica stopped (its lease expired) ends it at once.
    let orphan = enqueue(store, &JobSpec::from(ImportSpmd { dir: "/orphan".into() }), None).await.unwrap();
    assert_eq!(jobs::claim_next(store, short).await.unwrap().unwrap().id, orphan);
    tokio::time::sleep(Duration::from_millis(400)).await;
    let after = jobs::request_cancel(store, &orphan).await.unwrap().unwrap();
    assert_eq!(after.state, JobState::Canceled, "{after:?}");
    seen.push(format!("by state {:?}", jobs::count_by_state(store).await.unwrap()));
    seen
}

#[tokio::test]
async fn the_store_answers_alike_on_sqlite_and_postgres() {
    let tables = tempfile::tempdir().unwrap();
    // Half the encounters that can be are scenes, so that both backends group and split them.
    let generator = cyclesafe::data::GeneratorConfig { events: 40, seed: 11, scene_share: 0.5 };
    synthetic::generate(tables.path(), &generator, |_| {}).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let sqlite = Store::open(&StoreUrl::Sqlite(dir.path().join("s.sqlite"))).await.unwrap();
    let on_sqlite = exercise(&sqlite, tables.path()).await;
    let pg_url: StoreUrl = fresh_database("alike").await.parse().unwrap();
    let postgres = Store::open(&pg_url).await.unwrap();
    assert_eq!(postgres.backend(), cyclesafe::store::Backend::Postgres);
    let on_postgres = exercise(&postgres, tables.path()).await;
    assert_eq!(on_sqlite, on_postgres);
    // Opening again applies no migration twice.
    postgres.close().await;
    Store::open(&pg_url).await.unwrap().close().await;
}

/// The quick profile's data and artifacts in `root`, with the events in the PostgreSQL
/// database at `url` (made by the real binary).
fn prepare(root: &Path, url: &str) -> Vec<String> {
    let overrides = vec![
        format!("artifacts.dir={:?}", root.join("artifacts").display().to_string()),
        format!("store.url={url:?}"),
        // The evaluation takes a few seconds, so that a replica can be killed while it runs.
        "evaluation.bootstrap=400000".to_owned(),
    ];
    for cmd in [&["data", "ensure"][..], &["precompute"][..]] {
        let out = cyclesafe(&overrides, root).args(cmd).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    overrides
}

fn cyclesafe(overrides: &[String], cwd: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cyclesafe"));
    c.args(["--profile", "quick"]).current_dir(cwd);
    for o in overrides {
        c.args(["--set", o]);
    }
    c
}

/// A replica: a real `cyclesafe serve` on 127.0.0.1 port 0, killed when dropped.
struct Replica {
    child: Option<Child>,
    port: u16,
}

impl Replica {
    fn start(overrides: &[String], cwd: &Path, name: &str) -> Self {
        let mut child = cyclesafe(overrides, cwd)
            .args(["serve", "--bind", "127.0.0.1:0"])
            .env("CYCLESAFE_REPLICA", name)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
        let port = line.trim().rsplit(':').next().unwrap().parse().unwrap_or_else(|_| panic!("{line}"));
        Self { child: Some(child), port }
    }

    fn call(&self, method: &str, path: &str, body: &str) -> (u16, String) {
        let mut stream = TcpStream::connect(("127.0.0.1", self.port)).unwrap();
        let request = format!(
            "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\
             Connection: close\r\n\r\n{body}",
            body.len()
        );
        stream.write_all(request.as_bytes()).unwrap();
        let mut out = String::new();
        stream.read_to_string(&mut out).unwrap();
        let status = out.split(' ').nth(1).and_then(|s| s.parse().ok()).unwrap_or(0);
        let body = out.split_once("\r\n\r\n").map(|(_, b)| b.to_owned()).unwrap_or_default();
        (status, body)
    }

    fn json(&self, method: &str, path: &str, body: &str) -> Value {
        let (status, text) = self.call(method, path, body);
        assert!((200..300).contains(&status), "{method} {path}: {status} {text}");
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"))
    }

    fn kill_9(&mut self) {
        let mut child = self.child.take().unwrap();
        child.kill().expect("SIGKILL the replica");
        let _ = child.wait();
    }
}

impl Drop for Replica {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Polls `replica` until job `id` satisfies `done`; its last status.
fn wait_job(replica: &Replica, id: &str, seconds: u64, done: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(seconds);
    loop {
        let job = replica.json("GET", &format!("/v1/jobs/{id}"), "");
        if done(&job) || Instant::now() > deadline {
            return job;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

async fn count(url: &str, sql: &str) -> i64 {
    let store = Store::open(&url.parse().unwrap()).await.unwrap();
    let n = sqlx::query_scalar(sql).fetch_one(store.pool()).await.unwrap();
    store.close().await;
    n
}

#[tokio::test(flavor = "multi_thread")]
async fn two_replicas_finish_ten_jobs_each_exactly_once_and_cancel_across_replicas() {
    let root = tempfile::tempdir().unwrap();
    let url = fresh_database("replicas").await;
    let mut overrides = prepare(root.path(), &url);
    overrides.push("evaluation.bootstrap=100000".into());
    overrides.push("service.job_lease_s=1.5".into());
    let a = Replica::start(&overrides, root.path(), "replica-a");
    let b = Replica::start(&overrides, root.path(), "replica-b");
    // Both serve the same artifact set and see each other (once both have recorded themselves).
    let deadline = Instant::now() + Duration::from_secs(20);
    let (seen, ids) = loop {
        let seen = a.json("GET", "/v1/artifacts", "");
        let ids: Vec<String> =
            seen["replicas"].as_array().unwrap().iter().map(|r| r["id"].as_str().unwrap().to_owned()).collect();
        if ids.len() == 2 || Instant::now() > deadline {
            break (seen, ids);
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(seen["store"], "postgres");
    assert_eq!(ids, ["replica-a", "replica-b"]);
    assert_eq!(b.json("GET", "/v1/artifacts", "")["artifact_set"], seen["artifact_set"]);
    let set = seen["artifact_set"].as_str().unwrap();
    assert_eq!(a.call("GET", "/readyz", ""), (200, format!("ready; serving artifact set {}", &set[..12])));
    let jobs: Vec<String> = (0..10)
        .map(|_| a.json("POST", "/v1/jobs", r#"{"kind": "evaluate"}"#)["id"].as_str().unwrap().to_owned())
        .collect();
    let mut ran_on = std::collections::BTreeMap::new();
    for id in &jobs {
        let job = wait_job(&b, id, 180, |j| j["status"] == "succeeded" || j["status"] == "failed");
        assert_eq!(job["status"], "succeeded", "{job}");
        assert_eq!(job["attempts"], 1, "{job}");
        *ran_on.entry(job["replica"].as_str().unwrap().to_owned()).or_insert(0) += 1;
    }
    assert_eq!(ran_on.len(), 2, "both replicas ran jobs: {ran_on:?}");
    // Each job stored exactly one evaluation run, and each run belongs to one job.
    assert_eq!(count(&url, "SELECT COUNT(*) FROM evaluation_runs").await, 10);
    assert_eq!(count(&url, "SELECT COUNT(DISTINCT result_run_id) FROM jobs WHERE kind = 'evaluate'").await, 10);
    let metrics = a.call("GET", "/metrics", "").1;
    for r in ["replica-a", "replica-b"] {
        assert!(metrics.contains(&format!("cyclesafe_jobs_by_replica{{replica=\"{r}\",status=\"succeeded\"}}")), "{r}");
    }
    // A cancel sent to one replica stops the job the other runs.
    let slow: Vec<String> = vec!["evaluation.bootstrap=1000000".into()];
    drop((a, b));
    let both: Vec<String> = overrides.iter().chain(&slow).cloned().collect();
    let a = Replica::start(&both, root.path(), "replica-a");
    let b = Replica::start(&both, root.path(), "replica-b");
    let id = a.json("POST", "/v1/jobs", r#"{"kind": "evaluate"}"#)["id"].as_str().unwrap().to_owned();
    let running = wait_job(&a, &id, 60, |j| j["status"] == "processing" && j["progress"].as_f64() > Some(0.5));
    let runner = running["replica"].as_str().unwrap().to_owned();
    let other = if runner == "replica-a" { &b } else { &a };
    let (status, _) = other.call("POST", &format!("/v1/jobs/{id}/cancel"), "");
    assert_eq!(status, 202);
    let ended = wait_job(&a, &id, 60, |j| j["status"] != "processing");
    assert_eq!(ended["status"], "canceled", "{ended}");
    assert_eq!(ended["replica"], runner.as_str());
    assert_eq!(count(&url, "SELECT COUNT(*) FROM evaluation_runs").await, 10, "a canceled job stores nothing");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_job_of_a_killed_replica_is_finished_by_another_once_its_lease_expires() {
    let root = tempfile::tempdir().unwrap();
    let url = fresh_database("takeover").await;
    let mut overrides = prepare(root.path(), &url);
    overrides.push("evaluation.bootstrap=1000000".into());
    overrides.push("service.job_lease_s=1.5".into());
    let mut a = Replica::start(&overrides, root.path(), "replica-a");
    let id = a.json("POST", "/v1/jobs", r#"{"kind": "evaluate"}"#)["id"].as_str().unwrap().to_owned();
    let running = wait_job(&a, &id, 60, |j| j["status"] == "processing");
    assert_eq!(running["replica"], "replica-a", "{running}");
    a.kill_9();
    let killed_at = Instant::now();
    let b = Replica::start(&overrides, root.path(), "replica-b");
    let done = wait_job(&b, &id, 120, |j| j["status"] == "succeeded" || j["status"] == "failed");
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!((done["replica"].as_str(), done["attempts"].as_i64()), (Some("replica-b"), Some(2)), "{done}");
    assert!(killed_at.elapsed() >= Duration::from_millis(1000), "taken over only after the lease expired");
    assert_eq!(count(&url, "SELECT COUNT(*) FROM evaluation_runs").await, 1, "nothing duplicated");
}

#[tokio::test(flavor = "multi_thread")]
async fn an_import_into_postgres_is_all_or_nothing_under_kill_9() {
    let work = tempfile::tempdir().unwrap();
    let tables = work.path().join("tables");
    synthetic::generate(&tables, &cyclesafe::data::GeneratorConfig::plain(1500, 8), |_| {}).unwrap();
    let url = fresh_database("import").await;
    let overrides = vec![format!("store.url={url:?}")];
    let consistent = |what: &str| {
        let url = url.clone();
        let what = what.to_owned();
        async move {
            let datasets = count(&url, "SELECT COUNT(*) FROM datasets").await;
            let events = count(&url, "SELECT COUNT(*) FROM events").await;
            let found = count(&url, "SELECT COALESCE(MAX(events_found), 0) FROM datasets").await;
            let samples = count(&url, "SELECT COUNT(*) FROM event_samples").await;
            let declared =
                count(&url, "SELECT CAST(COALESCE(SUM(samples), 0) AS BIGINT) FROM events WHERE status = 'kept'").await;
            let splits = count(&url, "SELECT COUNT(*) FROM splits").await;
            let kept = count(&url, "SELECT COUNT(*) FROM events WHERE status = 'kept'").await;
            assert!(datasets <= 1, "{what}");
            assert_eq!(events, found, "{what}: all of the dataset's events or none");
            assert_eq!(samples, declared, "{what}: every kept event's samples");
            assert_eq!(splits, kept, "{what}: every kept event has a split");
            datasets
        }
    };
    let mut interrupted = 0;
    for delay_ms in [150, 300, 500, 800] {
        let mut child = cyclesafe(&overrides, work.path())
            .args(["data", "import-spmd"])
            .arg(&tables)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(delay_ms));
        let finished = child.try_wait().unwrap().is_some();
        let _ = child.kill(); // it may have finished already
        let _ = child.wait();
        let datasets = consistent(&format!("killed after {delay_ms} ms")).await;
        if datasets == 0 {
            interrupted += 1;
        } else {
            assert!(finished || datasets == 1);
            break;
        }
    }
    assert!(interrupted > 0, "at least one import was killed before it committed");
    // A last run completes it, and the store holds the whole dataset once.
    let out = cyclesafe(&overrides, work.path()).args(["data", "import-spmd"]).arg(&tables).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(consistent("after a complete import").await, 1);
}

/// Queues `spec` as it is, past the admission (the queue's own tests).
async fn enqueue(
    store: &Store,
    spec: &JobSpec,
    artifact_set: Option<&str>,
) -> Result<String, cyclesafe::store::StoreError> {
    let parameters = spec.parameters();
    jobs::create(store, spec.new_job(&parameters), artifact_set).await
}
