//! Training as jobs, run by `cyclesafe worker` processes over a real PostgreSQL and a real
//! S3-compatible object store (SeaweedFS), both on loopback, started by
//! `scripts/with-postgres.sh` and `scripts/with-object-store.sh` (the test command does
//! both). The faults: a worker killed with SIGKILL in the middle of a training run, the
//! object store stopped for 10 s, PostgreSQL restarted; the sweeps succeed, each run is
//! trained by exactly one child job, and the artifacts are byte for byte those of a local
//! `cyclesafe precompute` of the same runs. Then a worker stopped with SIGTERM hands its run
//! back to the queue, and a canceled sweep ends its children.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use cyclesafe::app::jobs::sweep::Sweep;
use cyclesafe::app::jobs::train_policy::TrainPolicy;
use cyclesafe::app::jobs::{JobKind, JobSpec};
use cyclesafe::jobs::{Job, JobState};
use cyclesafe::nav::PolicyName;
use cyclesafe::store::Store;
use sqlx::migrate::MigrateDatabase;

fn env_or_panic(name: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| {
        panic!(
            "{name} is not set: run the tests through `bash scripts/test.sh`, or `bash scripts/with-postgres.sh \
             bash scripts/with-object-store.sh cargo test --test workers`, which start PostgreSQL and the object \
             store on loopback"
        )
    })
}

/// The settings every process of the test shares: runs long enough (about 8 s each here) to
/// be killed in the middle, short leases so that a dead worker's run is taken over soon.
fn shared_settings(store_url: &str) -> Vec<String> {
    vec![
        format!("store.url={store_url:?}"),
        "dqn.max_steps=20000".into(),
        "dqn.patience=1000".into(),
        "dqn.seed=31".into(),
        "dqn.seeds=2".into(),
        "service.job_lease_s=3.0".into(),
    ]
}

fn cyclesafe(settings: &[String], cache: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cyclesafe"));
    c.args(["--profile", "quick"]).current_dir(cache.parent().unwrap());
    for s in settings {
        c.args(["--set", s]);
    }
    c.args(["--set", &format!("artifacts.dir={:?}", cache.display().to_string())]);
    c
}

/// A `cyclesafe worker` with its own artifact cache, its log in a file; killed when dropped.
struct Worker {
    child: Option<Child>,
    log: PathBuf,
}

impl Worker {
    fn start(name: &str, settings: &[String], root: &Path, artifacts_url: &str) -> Self {
        let cache = root.join(format!("cache-{name}"));
        let log = root.join(format!("{name}.log"));
        let child = cyclesafe(settings, &cache)
            .args(["--artifacts-url", artifacts_url, "worker", "--slots", "1"])
            .env("CYCLESAFE_REPLICA", name)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        Self { child: Some(child), log }
    }

    fn kill_9(&mut self) {
        let mut child = self.child.take().unwrap();
        child.kill().expect("SIGKILL the worker");
        let _ = child.wait();
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// SIGTERM, and the worker's clean exit.
fn sigterm(worker: &mut Worker) {
    let mut child = worker.child.take().unwrap();
    let pid = libc::pid_t::try_from(child.id()).unwrap();
    // SAFETY: kill(2) with a live child's pid and a valid signal has no memory effects.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let exit = child.wait().unwrap();
    assert!(exit.success(), "the worker exits cleanly on SIGTERM: {exit:?}\n{}", worker.log());
}

fn ctl(variable: &str, action: &str) {
    let command = env_or_panic(variable);
    let out = Command::new("sh").args(["-c", &format!("{command} {action}")]).output().unwrap();
    assert!(out.status.success(), "{command} {action}: {}", String::from_utf8_lossy(&out.stderr));
}

async fn job(store: &Store, id: &str) -> Job {
    loop {
        // The store may be restarting: ask again.
        match cyclesafe::store::jobs::get(store, id).await {
            Ok(Some(j)) => return j,
            Ok(None) => panic!("no job {id}"),
            Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
}

async fn children(store: &Store, id: &str) -> Vec<Job> {
    loop {
        match cyclesafe::store::jobs::children(store, id).await {
            Ok(c) => return c,
            Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
}

async fn wait_finished(store: &Store, id: &str, seconds: u64) -> Job {
    let deadline = Instant::now() + Duration::from_secs(seconds);
    loop {
        let j = job(store, id).await;
        if j.state.is_finished() || Instant::now() > deadline {
            return j;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

fn sweep(seeds: Vec<u64>) -> JobSpec {
    JobSpec::from(Sweep {
        policies: vec![PolicyName::Fisac19, PolicyName::Ours],
        seeds,
        configurations: Default::default(),
    })
}

/// The sha256 of each `.onnx` and `.npy` file of a folder, by name.
fn hashes(dir: &Path, names: &[String]) -> Vec<(String, String)> {
    names
        .iter()
        .map(|n| {
            let bytes = std::fs::read(dir.join(n)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(n).display()));
            (n.clone(), cyclesafe::artifact::sha256_hex(&bytes))
        })
        .collect()
}

/// A `cyclesafe serve` on port 0 that runs no jobs, with its own cache of the shared artifacts.
fn serve(settings: &[String], cache: &Path, artifacts_url: &str) -> (common::Server, u16) {
    let mut overrides = settings.to_vec();
    overrides.push(format!("artifacts.dir={:?}", cache.display().to_string()));
    overrides.push("service.job_kinds=[]".into());
    let global = ["--artifacts-url", artifacts_url];
    common::spawn_server_with(
        &overrides,
        cache.parent().unwrap(),
        &global,
        Stdio::null(),
        &[("CYCLESAFE_REPLICA", "server")],
    )
}

fn value_status(port: u16) -> u16 {
    let body = r#"{"state": {"dx": 8.0, "dv": -2.0, "dy": 1.0, "speed": 10.0}}"#;
    let request = format!(
        "POST /v1/safety/value HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\
         Connection: close\r\n\r\n{body}",
        body.len()
    );
    common::http(port, &request).split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sweeps_survive_a_killed_worker_a_stopped_object_store_and_a_restarted_database() {
    // A fresh database and a fresh prefix of the bucket.
    sqlx::any::install_default_drivers();
    let mut url = url::Url::parse(&env_or_panic("CYCLESAFE_TEST_POSTGRES_URL")).unwrap();
    url.set_path(&format!("workers_{}", uuid::Uuid::new_v4().simple()));
    let store_url = url.to_string();
    sqlx::Any::create_database(&store_url).await.unwrap();
    let artifacts_url = format!("{}/{}", env_or_panic("CYCLESAFE_TEST_S3_URL"), uuid::Uuid::new_v4().simple());
    let root = tempfile::tempdir().unwrap();
    let root = root.path();
    let started = Instant::now();
    let phase = |what: &str| eprintln!("workers: {what} after {:.1} s", started.elapsed().as_secs_f64());
    let settings = shared_settings(&store_url);
    let out = cyclesafe(&settings, &root.join("reference")).args(["data", "ensure"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let names = artifact_names();
    let reference = reference(&settings, root);
    phase("the reference precompute");
    let store = Store::open(&store_url.parse().unwrap()).await.unwrap();
    let at = Place { store: &store, settings: &settings, root, artifacts_url: &artifacts_url };
    let (w2, published) = first_sweep_through_a_killed_worker_and_a_stopped_object_store(&at, &phase).await;
    assert_eq!(fetched_fresh(&at, &names), reference, "the sweep's artifacts are the reference's, byte for byte");
    second_sweep_through_a_restarted_database(&at, &published, &w2, &phase).await;
    let w4 = a_stopped_worker_hands_its_run_back(&at, w2).await;
    a_canceled_sweep_ends_its_children(&at, &w4).await;
    phase("SIGTERM hand-back and sweep cancellation");
    store.close().await;
}

/// Where the test's processes meet: the store, their settings, the folder and the bucket.
struct Place<'a> {
    store: &'a Store,
    settings: &'a [String],
    root: &'a Path,
    artifacts_url: &'a str,
}

/// The artifacts compared: both value functions, the comfort model, two seeds of each policy.
fn artifact_names() -> Vec<String> {
    let mut names: Vec<String> =
        ["value_nominal.npy", "value_comfort.npy", "comfort_model.onnx"].map(String::from).into();
    for p in ["fisac19", "ours"] {
        for seed in [31, 32] {
            names.push(format!("policy_{p}_seed{seed}.onnx"));
        }
    }
    names
}

/// The reference: the same runs by a local precompute, with no object store and no fault.
fn reference(settings: &[String], root: &Path) -> Vec<(String, String)> {
    let out = cyclesafe(settings, &root.join("reference")).arg("precompute").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    hashes(&root.join("reference"), &artifact_names())
}

/// A sweep over two seeds while one worker is killed in a run and the object store stops
/// for 10 s: it succeeds, each run trained once, the killed one by the other worker. Gives
/// that worker and the set the sweep published.
async fn first_sweep_through_a_killed_worker_and_a_stopped_object_store(
    at: &Place<'_>,
    phase: &impl Fn(&str),
) -> (Worker, String) {
    let (store, settings, root, artifacts_url) = (at.store, at.settings, at.root, at.artifacts_url);
    let mut w1 = Worker::start("w1", settings, root, artifacts_url);
    let w2 = Worker::start("w2", settings, root, artifacts_url);
    let id = common::enqueue(store, &sweep(vec![31, 32]), None).await;

    // Kill w1 in the middle of a training run.
    let deadline = Instant::now() + Duration::from_secs(120);
    let killed = loop {
        let running = children(store, &id).await.into_iter().find(|j| {
            j.kind == JobKind::TrainPolicy.as_str()
                && j.state == JobState::Processing
                && j.replica.as_deref() == Some("w1")
                && j.progress > 0.2
        });
        if let Some(j) = running {
            break j;
        }
        assert!(Instant::now() < deadline, "w1 never got far into a training run:\n{}", w1.log());
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    w1.kill_9();
    phase(&format!("w1 killed at {:.0} % of {:?}", 100.0 * killed.progress, killed.parameters));
    // Then stop the object store for at least 10 s, until w2 has met it stopped (it finishes
    // its run and uploads, or fetches for the next).
    ctl("CYCLESAFE_TEST_S3_CTL", "pause");
    tokio::time::sleep(Duration::from_secs(10)).await;
    let deadline = Instant::now() + Duration::from_secs(90);
    while !w2.log().contains("retrying") && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    ctl("CYCLESAFE_TEST_S3_CTL", "resume");
    phase("the object store back");
    let done = wait_finished(store, &id, 300).await;
    assert_eq!(done.state, JobState::Succeeded, "{done:?}\nw2:\n{}", w2.log());
    phase("the first sweep done");
    let taken_over = job(store, &killed.id).await;
    assert_eq!(taken_over.state, JobState::Succeeded, "{taken_over:?}");
    assert_eq!(taken_over.replica.as_deref(), Some("w2"), "the killed run was finished by the other worker");
    assert_eq!(taken_over.attempts, 2, "claimed by w1, then taken over by w2");
    // One child per run, each succeeded once.
    let kids = children(store, &id).await;
    let mut runs: Vec<(PolicyName, u64)> = kids
        .iter()
        .filter_map(|j| match JobSpec::of(j) {
            Ok(JobSpec::TrainPolicy(TrainPolicy { policy, seed, .. })) => Some((policy, seed)),
            _ => None,
        })
        .collect();
    runs.sort_by_key(|(p, s)| (p.as_str(), *s));
    let want = [(PolicyName::Fisac19, 31), (PolicyName::Fisac19, 32), (PolicyName::Ours, 31), (PolicyName::Ours, 32)];
    assert_eq!(runs, want);
    assert!(kids.iter().all(|j| j.state == JobState::Succeeded), "{kids:?}");
    // The sweep trained the configured seeds: it published their set through the object store.
    let published = done.result.as_ref().and_then(|r| r["published"]["artifact_set"].as_str()).map(str::to_owned);
    let published = published.unwrap_or_else(|| panic!("the sweep published no set: {:?}", done.result));
    assert!(w2.log().contains("retrying"), "w2 met the object store stopped (and went on):\n{}", w2.log());

    (w2, published)
}

/// What the object store holds, fetched into a fresh cache (nothing remade): the hashes of
/// `names` there.
fn fetched_fresh(at: &Place<'_>, names: &[String]) -> Vec<(String, String)> {
    let fresh = at.root.join("cache-fresh");
    let out =
        cyclesafe(at.settings, &fresh).args(["--artifacts-url", at.artifacts_url, "precompute"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        !stdout.contains("(trained;") && !stdout.contains("(written;"),
        "everything was fetched, nothing remade:\n{stdout}"
    );
    hashes(&fresh, names)
}

/// A server reads the published set from the object store; PostgreSQL restarts during a
/// second sweep while value queries go on: every query is answered, the sweep succeeds.
async fn second_sweep_through_a_restarted_database(
    at: &Place<'_>,
    published: &str,
    w2: &Worker,
    phase: &impl Fn(&str),
) {
    let (store, settings, root, artifacts_url) = (at.store, at.settings, at.root, at.artifacts_url);
    let (server, port) = serve(settings, &root.join("cache-server"), artifacts_url);
    let sets: serde_json::Value =
        serde_json::from_str(common::get(port, "/v1/artifact-sets").split("\r\n\r\n").nth(1).unwrap()).unwrap();
    assert_eq!(
        (&sets["serving"], &sets["sets"][0]["id"]),
        (&serde_json::json!(published), &serde_json::json!(published)),
        "{sets}"
    );
    // Its frozen folder, manifest included, is in the object store.
    let storage = cyclesafe::artifact::storage::ArtifactStorage::open(Some(artifacts_url)).unwrap();
    let fetched = root.join("fetched-set");
    let files = storage.pull(&fetched, &cyclesafe::app::sets::relative(published)).await.unwrap();
    assert!(files > 4 && fetched.join(cyclesafe::app::sets::MANIFEST).exists(), "{files} files of set {published}");
    let second = common::enqueue(store, &sweep(vec![33]), None).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let querying = std::thread::spawn(move || {
        let until = Instant::now() + Duration::from_secs(8);
        let mut statuses = Vec::new();
        while Instant::now() < until {
            statuses.push(value_status(port));
            std::thread::sleep(Duration::from_millis(20));
        }
        statuses
    });
    ctl("CYCLESAFE_TEST_POSTGRES_CTL", "restart");
    phase("PostgreSQL restarted");
    let statuses = querying.join().unwrap();
    drop(server);
    assert!(
        statuses.len() > 50 && statuses.iter().all(|&s| s == 200),
        "value answers during the restart: {statuses:?}"
    );
    let done = wait_finished(store, &second, 300).await;
    assert_eq!(done.state, JobState::Succeeded, "{done:?}\nw2:\n{}", w2.log());
    phase("the second sweep done");
}

/// SIGTERM: a worker hands its running job back to the queue (not counted) and exits;
/// another runs it. Gives that other worker.
async fn a_stopped_worker_hands_its_run_back(at: &Place<'_>, mut w2: Worker) -> Worker {
    let (store, settings, root, artifacts_url) = (at.store, at.settings, at.root, at.artifacts_url);
    sigterm(&mut w2);
    let mut w3 = Worker::start("w3", settings, root, artifacts_url);
    let run = JobSpec::from(TrainPolicy { policy: PolicyName::Fisac19, seed: 36, budget: None, configuration: None });
    let handed = common::enqueue(store, &run, None).await;
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let j = job(store, &handed).await;
        if j.state == JobState::Processing && j.progress > 0.1 {
            break;
        }
        assert!(Instant::now() < deadline, "w3 never got into the run: {j:?}\n{}", w3.log());
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    sigterm(&mut w3);
    assert!(w3.log().contains("handed back"), "{}", w3.log());
    let back = job(store, &handed).await;
    assert_eq!((back.state, back.attempts, back.replica.as_deref()), (JobState::Enqueued, 0, None), "{back:?}");
    let w4 = Worker::start("w4", settings, root, artifacts_url);
    let done = wait_finished(store, &handed, 120).await;
    assert_eq!(done.state, JobState::Succeeded, "the handed-back run: {done:?}\n{}", w4.log());
    assert_eq!((done.replica.as_deref(), done.attempts), (Some("w4"), 1), "the hand-back was not counted");
    w4
}

/// Cancel a running sweep: its children end too.
async fn a_canceled_sweep_ends_its_children(at: &Place<'_>, w4: &Worker) {
    let store = at.store;
    let busy = common::enqueue(store, &sweep(vec![37, 38]), None).await;
    let deadline = Instant::now() + Duration::from_secs(60);
    while !children(store, &busy).await.iter().any(|c| c.kind == JobKind::TrainPolicy.as_str()) {
        assert!(Instant::now() < deadline, "the sweep enqueued no run:\n{}", w4.log());
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    cyclesafe::store::jobs::request_cancel(store, &busy).await.unwrap();
    let canceled = wait_finished(store, &busy, 60).await;
    assert_eq!(canceled.state, JobState::Canceled, "{canceled:?}");
    let deadline = Instant::now() + Duration::from_secs(60);
    while children(store, &busy).await.iter().any(|c| !c.state.is_finished()) && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let kids = children(store, &busy).await;
    assert!(kids.iter().all(|c| c.state.is_finished()), "every child of a canceled sweep ends: {kids:?}");
    assert!(kids.iter().any(|c| c.state == JobState::Canceled), "{kids:?}");
}
