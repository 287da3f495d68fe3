//! The dashboard at `/` in a real browser: Debian's chromium, headless, driven through
//! chromedriver (WebDriver) by fantoccini, against a live `cyclesafe serve` on loopback with
//! a bearer token. `scripts/test.sh` installs chromium and chromium-driver when missing;
//! without them this test fails and says so.
//!
//! With `CYCLESAFE_UPDATE_SCREENSHOTS=1` the screenshot goes to `docs/figures/dashboard.png`
//! (docs/http.md shows it); otherwise to a temporary folder.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fantoccini::actions::{InputSource, MOUSE_BUTTON_LEFT, MouseActions, PointerAction};
use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{Value, json};

const TOKEN: &str = "browser-test-token";

/// Kills the process when dropped.
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The browser's own profile folder; every chromium process of the test names it, so that
/// all of them are killed when this is dropped, whether the test passed or not.
struct Profile(tempfile::TempDir);

impl Drop for Profile {
    fn drop(&mut self) {
        let _ = Command::new("pkill").args(["-9", "-f", &self.0.path().display().to_string()]).status();
    }
}

fn chromedriver() -> PathBuf {
    ["/usr/bin/chromedriver", "/usr/lib/chromium/chromedriver"]
        .into_iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
        .unwrap_or_else(|| {
            panic!("chromedriver is missing: sudo apt-get install -y chromium chromium-driver (scripts/test.sh does)")
        })
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// The real binary with the quick profile on `root`'s data and artifacts.
fn cyclesafe(root: &Path) -> Command {
    let overrides = [
        format!("artifacts.dir={:?}", root.join("artifacts").display().to_string()),
        format!("store.url={:?}", root.join("store.sqlite").display().to_string()),
        "service.follow_interval_s=0.5".to_owned(),
        "service.job_slots=2".to_owned(),
    ];
    let mut c = Command::new(env!("CARGO_BIN_EXE_cyclesafe"));
    c.args(["--profile", "quick"]).current_dir(root);
    for o in &overrides {
        c.args(["--set", o]);
    }
    c
}

/// Runs `args` to its end; it must succeed.
fn run(root: &Path, args: &[&str]) {
    let out = cyclesafe(root).args(args).output().unwrap();
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// Quick-profile data and the nominal value function in `root`, and a server on them (which
/// runs the jobs that make the rest); its port.
fn serve(root: &Path) -> (Running, u16) {
    run(root, &["data", "ensure"]);
    run(root, &["precompute", "--nominal-only"]);
    let mut child = cyclesafe(root)
        .args(["serve", "--bind", "127.0.0.1:0"])
        .env("CYCLESAFE_TOKEN", TOKEN)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let port = line.trim().rsplit(':').next().unwrap().parse().unwrap_or_else(|_| panic!("{line}"));
    (Running(child), port)
}

/// A JSON request to 127.0.0.1:`port`; the answer's body.
fn post(port: u16, path: &str, body: &str) -> Value {
    let mut stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
    let request = format!(
        "POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\
         Connection: close\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(request.as_bytes()).unwrap();
    let mut out = String::new();
    stream.read_to_string(&mut out).unwrap();
    let (_, body) = out.split_once("\r\n\r\n").unwrap();
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {out}"))
}

/// Evaluates `script` in the page until it returns something other than null (or `seconds` pass).
async fn wait_for(client: &Client, script: &str, seconds: u64) -> Value {
    let deadline = Instant::now() + Duration::from_secs(seconds);
    let mut polls = 0;
    loop {
        polls += 1;
        let v = tokio::time::timeout(Duration::from_secs(20), client.execute(script, vec![]))
            .await
            .unwrap_or_else(|_| panic!("the browser did not answer within 20 s (poll {polls}) to: {script}"))
            .unwrap();
        if !v.is_null() || Instant::now() > deadline {
            return v;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The browser's console entries of level SEVERE, from chromedriver's log endpoint.
fn severe_console_entries(driver_port: u16, session: &str) -> Vec<Value> {
    let mut stream = TcpStream::connect(("127.0.0.1", driver_port)).unwrap();
    let body = r#"{"type": "browser"}"#;
    let request = format!(
        "POST /session/{session}/se/log HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(request.as_bytes()).unwrap();
    // chromedriver keeps the connection open: read the head, then Content-Length bytes.
    let mut reader = BufReader::new(stream);
    let mut head = String::new();
    let mut length = 0;
    loop {
        let mut line = String::new();
        reader.read_line(&mut line).unwrap();
        if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
            length = v.trim().parse().unwrap();
        }
        head += &line;
        if line == "\r\n" || line.is_empty() {
            break;
        }
    }
    let mut body = vec![0; length];
    reader.read_exact(&mut body).unwrap();
    let json_text = String::from_utf8(body).unwrap();
    let v: Value = serde_json::from_str(&json_text).unwrap_or_else(|e| panic!("{e}: {head}\n{json_text}"));
    v["value"]
        .as_array()
        .unwrap_or_else(|| panic!("no log entries: {v}"))
        .iter()
        .filter(|e| e["level"] == "SEVERE")
        .cloned()
        .collect()
}

#[tokio::test(flavor = "multi_thread")]
async fn the_dashboard_works_in_a_real_browser() {
    let root = tempfile::tempdir().unwrap();
    let (_server, port) = serve(root.path());
    let driver_port = free_port();
    let profile = Profile(tempfile::tempdir().unwrap());
    let _driver = Running(
        Command::new(chromedriver())
            .arg(format!("--port={driver_port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let client = session(driver_port, profile.0.path()).await;
    the_dashboard_shows_what_is_computing(&client, port, root.path()).await;
    the_dashboard_loads(&client, port).await;
    the_explorer_answers_a_click_as_the_api_does(&client, port).await;
    an_evaluation_submitted_from_the_page_shows_table_i(&client).await;

    // No error anywhere: neither the page's own record nor the browser's console.
    let errors = client.execute("return window.__errors;", vec![]).await.unwrap();
    assert_eq!(errors, json!([]), "errors on the page");
    let session = client.session_id().await.unwrap().unwrap();
    let severe = severe_console_entries(driver_port, &session);
    assert!(severe.is_empty(), "console errors: {severe:?}");

    let png = client.screenshot().await.unwrap();
    let path = if std::env::var_os("CYCLESAFE_UPDATE_SCREENSHOTS").is_some() {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/figures/dashboard.png")
    } else {
        root.path().join("dashboard.png")
    };
    std::fs::write(&path, &png).unwrap();
    assert!(png.starts_with(b"\x89PNG"), "a PNG screenshot");
    client.close().await.unwrap();
}

/// A headless Chromium session through the chromedriver on `driver_port`.
async fn session(driver_port: u16, profile: &Path) -> Client {
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        json!({"args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                        "--window-size=1400,1300", "--hide-scrollbars",
                        format!("--user-data-dir={}", profile.display())]}),
    );
    caps.insert("goog:loggingPrefs".into(), json!({"browser": "ALL"}));
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        match ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
            .capabilities(caps.clone())
            .connect(&format!("http://127.0.0.1:{driver_port}"))
            .await
        {
            Ok(c) => break c,
            Err(e) if Instant::now() < deadline => {
                let _ = e;
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => panic!("cannot start a chromium session through chromedriver: {e}"),
        }
    }
}

/// Served with the nominal value function alone, the page says what the set lacks; once
/// `precompute --jobs` has made the rest (with the server's jobs), the banner goes and the
/// page shows the complete set, without a reload of the page.
async fn the_dashboard_shows_what_is_computing(client: &Client, port: u16, root: &Path) {
    client.goto(&format!("http://127.0.0.1:{port}/")).await.unwrap();
    let banner =
        wait_for(client, "const b = document.getElementById('computing'); return b.hidden ? null : b.innerText;", 30)
            .await;
    let banner = banner.as_str().unwrap_or_else(|| panic!("no banner: {banner}"));
    assert!(banner.contains("without 6 part(s)") && banner.contains("policy_ours_seed22"), "{banner}");
    assert!(banner.contains("precompute --jobs"), "no job is making them yet: {banner}");
    let status = client.find(Locator::Id("status")).await.unwrap().text().await.unwrap();
    assert!(status.starts_with("ready for what it serves"), "{status}");
    let root = root.to_owned();
    tokio::task::spawn_blocking(move || run(&root, &["precompute", "--jobs"])).await.unwrap();
    let gone = wait_for(client, "return document.getElementById('computing').hidden ? true : null;", 60).await;
    assert_eq!(gone, true, "the banner stays after the set was completed");
}

/// The page's status, artifacts and the explorer's map load.
async fn the_dashboard_loads(client: &Client, port: u16) {
    let base = format!("http://127.0.0.1:{port}");
    client.goto(&format!("{base}/")).await.unwrap();
    let ready = wait_for(
        client,
        "const s = document.getElementById('status').textContent; return s.startsWith('ready') ? s : null;",
        30,
    )
    .await;
    assert!(ready.as_str().is_some_and(|r| r.starts_with("ready; serving artifact set ")), "{ready}");
    let artifacts = wait_for(
        client,
        "const n = document.querySelectorAll('#artifact-rows tr').length; return n > 0 ? n : null;",
        30,
    )
    .await;
    assert_eq!(artifacts, 7, "value functions, comfort model and four policy runs");
    wait_for(client, "return document.getElementById('dy').options.length > 0 ? true : null;", 30).await;
}

/// The explorer answers a click with what the API gives for that state.
async fn the_explorer_answers_a_click_as_the_api_does(client: &Client, port: u16) {
    let canvas = client.find(Locator::Id("slice")).await.unwrap();
    let click = MouseActions::new("mouse".into())
        .then(PointerAction::MoveToElement { element: canvas, duration: None, x: 60, y: -40 })
        .then(PointerAction::Down { button: MOUSE_BUTTON_LEFT })
        .then(PointerAction::Up { button: MOUSE_BUTTON_LEFT });
    client.perform_actions(click).await.unwrap();
    let shown = wait_for(
        client,
        "const d = document.getElementById('point-value').dataset.value; return d === undefined ? null : d;",
        30,
    )
    .await;
    let clicked: Value = serde_json::from_str(
        client
            .execute("return document.getElementById('point-state').dataset.state;", vec![])
            .await
            .unwrap()
            .as_str()
            .unwrap(),
    )
    .unwrap();
    let function = client.execute("return document.getElementById('function').value;", vec![]).await.unwrap();
    let answer = post(port, "/v1/safety/value", &json!({"function": function, "state": clicked}).to_string());
    // The same double: JavaScript prints the shortest text that reads back to it, and the
    // server and this test read numbers exactly (serde_json's float_roundtrip).
    let (shown, api) = (shown.as_str().unwrap().parse::<f64>().unwrap(), answer["value"].as_f64().unwrap());
    assert_eq!(shown, api, "page and API for {clicked}");
    let unsafe_text = client.find(Locator::Id("point-unsafe")).await.unwrap().text().await.unwrap();
    assert_eq!(unsafe_text.starts_with("yes"), answer["unsafe"].as_bool().unwrap(), "{unsafe_text}");
    // The time to unsafe shown is the API's (empty: safe for the whole horizon).
    let time = client.execute("return document.getElementById('point-time').dataset.time;", vec![]).await.unwrap();
    let api_time = answer["time_to_unsafe"].as_f64().map_or(String::new(), |t| t.to_string());
    assert_eq!(time.as_str().map(|t| t.parse::<f64>().ok()), Some(api_time.parse::<f64>().ok()), "{answer}");
    // The time-to-unsafe map of the slice is drawn.
    let width = wait_for(client, "const i = document.getElementById('time-map'); return i.complete && i.naturalWidth > 0 ? i.naturalWidth : null;", 30).await;
    assert!(width.as_u64().unwrap() > 100, "{width}");
    // The point lies where the click was: right of the centre and above it.
    let [dx, dv] = ["dx", "dv"].map(|k| clicked[k].as_f64().unwrap());
    assert!(dx > 10.0 && dv > -5.0, "{clicked}");
    // The game with speed: the slice's speed goes with the state (10 m/s, the default).
    assert_eq!(clicked["speed"].as_f64(), Some(10.0), "{clicked}");
}

/// An evaluation submitted from the page (with the token) reaches `succeeded` and its Table
/// I appears; the event viewer shows Figure 2 of an evaluated event.
async fn an_evaluation_submitted_from_the_page_shows_table_i(client: &Client) {
    client.find(Locator::Id("token")).await.unwrap().send_keys(TOKEN).await.unwrap();
    client.find(Locator::Id("submit")).await.unwrap().click().await.unwrap();
    let status = wait_for(
        client,
        "const r = document.querySelector('#job-rows tr'); return r && ['succeeded', 'failed', 'canceled'].includes(r.dataset.status) ? r.dataset.status : null;",
        180,
    )
    .await;
    let answer = client.execute("return document.getElementById('submit-answer').textContent;", vec![]).await.unwrap();
    let rows = client.execute("return document.getElementById('job-rows').innerText;", vec![]).await.unwrap();
    assert_eq!(status, "succeeded", "submit: {answer}; jobs: {rows}");
    let table =
        wait_for(client, "const t = document.querySelector('#table1-body table'); return t ? t.innerText : null;", 30)
            .await;
    let table = table.as_str().unwrap();
    for policy in ["human", "fisac19", "fisac19+filter", "ours", "ours+filter"] {
        assert!(table.contains(policy), "{table}");
    }
    // The event viewer shows Figure 2 of an evaluated event.
    let width = wait_for(client, "const i = document.getElementById('event-picture'); return i.complete && i.naturalWidth > 0 ? i.naturalWidth : null;", 30).await;
    assert!(width.as_u64().unwrap() > 100, "{width}");
    // ... and the scene it was seen in (the quick profile's events are scenes of one).
    let scene =
        wait_for(client, "const s = document.getElementById('event-scene').textContent; return s ? s : null;", 30)
            .await;
    assert_eq!(scene.as_str(), Some("a scene of one cyclist"), "{scene}");
}
