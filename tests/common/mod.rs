//! What several test binaries share: quick-profile data and artifacts made once per binary by
//! the real binary, and a real server on 127.0.0.1 port 0.

#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

use cyclesafe::config::Config;

/// A temporary folder with quick-profile data and artifacts.
pub struct Fixture {
    _dir: tempfile::TempDir,
    /// Its root.
    pub root: PathBuf,
}

/// The overrides that point a configuration at `root`'s artifacts and store.
pub fn overrides(root: &Path) -> Vec<String> {
    vec![
        format!("artifacts.dir={:?}", root.join("artifacts").display().to_string()),
        format!("store.path={:?}", root.join("store.sqlite").display().to_string()),
    ]
}

/// Quick-profile data and artifacts, made once by the real binary.
pub fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_owned();
        for cmd in [&["data", "ensure"][..], &["precompute"][..]] {
            let mut args: Vec<String> = vec!["--profile".into(), "quick".into()];
            for o in overrides(&root) {
                args.push("--set".into());
                args.push(o);
            }
            args.extend(cmd.iter().map(|s| s.to_string()));
            let out = Command::new(env!("CARGO_BIN_EXE_cyclesafe")).args(&args).current_dir(&root).output().unwrap();
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        }
        Fixture { _dir: dir, root }
    })
}

/// The quick configuration of the fixture.
pub fn config() -> Config {
    Config::load(Some("quick"), None, &overrides(&fixture().root)).unwrap()
}

/// Sends `request` on a new connection and reads until the server closes it.
pub fn http(port: u16, request: &str) -> String {
    let mut stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
    stream.write_all(request.as_bytes()).unwrap();
    let mut out = String::new();
    stream.read_to_string(&mut out).unwrap();
    out
}

/// `GET path` with `Host: localhost`.
pub fn get(port: u16, path: &str) -> String {
    http(port, &format!("GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"))
}

/// A running server, killed when dropped (a failing test leaves none behind).
pub struct Server(pub Option<std::process::Child>);

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Starts the real binary on 127.0.0.1 port 0 with the quick profile and `overrides`;
/// returns the server and its port.
pub fn spawn_server(overrides: &[String], cwd: &Path) -> (Server, u16) {
    spawn_server_with(overrides, cwd, &[], Stdio::null(), &[])
}

/// [`spawn_server`] with extra global arguments before `serve`, its standard error to `log`
/// and environment variables `env`.
pub fn spawn_server_with(
    overrides: &[String],
    cwd: &Path,
    global: &[&str],
    log: Stdio,
    env: &[(&str, &str)],
) -> (Server, u16) {
    let mut args: Vec<String> = global.iter().map(|s| s.to_string()).collect();
    args.extend(["--profile".into(), "quick".into()]);
    for o in overrides {
        args.push("--set".into());
        args.push(o.clone());
    }
    args.extend(["serve".into(), "--bind".into(), "127.0.0.1:0".into()]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_cyclesafe"))
        .args(&args)
        .current_dir(cwd)
        .envs(env.iter().copied())
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let port: u16 = line.trim().rsplit(':').next().unwrap().parse().unwrap_or_else(|_| panic!("{line}"));
    (Server(Some(child)), port)
}

/// SIGTERM: graceful shutdown, exit code 0.
pub fn stop(mut server: Server) {
    let mut child = server.0.take().expect("running");
    let pid = libc::pid_t::try_from(child.id()).expect("a pid");
    // SAFETY: kill(2) with a live child's pid and a valid signal has no memory effects.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0, "SIGTERM the server");
    let exit = child.wait().unwrap();
    assert!(exit.success(), "{exit:?}");
}

/// What an in-process request got: the status, the headers and the body (JSON, or the
/// text as a JSON string when it is not JSON).
pub struct Answer {
    /// The status.
    pub status: axum::http::StatusCode,
    /// The headers.
    pub headers: axum::http::HeaderMap,
    /// The body.
    pub body: serde_json::Value,
}

/// One in-process JSON request to `app` (`body`: none, or the JSON text sent).
pub async fn request(app: &axum::Router, method: &str, uri: &str, body: Option<&str>) -> Answer {
    use tower::ServiceExt;
    let req = axum::http::Request::builder()
        .method(method)
        .uri(uri)
        .header("content-type", "application/json")
        .body(body.map_or_else(axum::body::Body::empty, |b| axum::body::Body::from(b.to_owned())))
        .unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    let (status, headers) = (resp.status(), resp.headers().clone());
    let bytes = axum::body::to_bytes(resp.into_body(), usize::MAX).await.unwrap();
    let body = serde_json::from_slice(&bytes)
        .unwrap_or_else(|_| serde_json::Value::String(String::from_utf8_lossy(&bytes).into_owned()));
    Answer { status, headers, body }
}

/// [`request`] with a body, as a tuple: the status, the body and the headers.
pub async fn call_json(
    app: &axum::Router,
    method: &str,
    uri: &str,
    body: &str,
) -> (axum::http::StatusCode, serde_json::Value, axum::http::HeaderMap) {
    let a = request(app, method, uri, Some(body)).await;
    (a.status, a.body, a.headers)
}

/// Queues `spec` as it is, past the admission (tests of the queue itself).
pub async fn enqueue(
    store: &cyclesafe::store::Store,
    spec: &cyclesafe::app::jobs::JobSpec,
    artifact_set: Option<&str>,
) -> String {
    let parameters = spec.parameters();
    cyclesafe::store::jobs::create(store, spec.new_job(&parameters), artifact_set).await.expect("queued")
}
