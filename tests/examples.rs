//! The examples the README and the manual mark as runnable (an HTML comment `<!-- runnable
//! -->` on the line before a fenced `sh` block) run, against a quick-profile server on
//! loopback and its artifacts: every command exits 0 and every curl gets a 2xx (the test
//! adds `--fail-with-body`), so that a changed request or option breaks a test, not a
//! reader.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

/// The runnable blocks of `page`: (the line of the fence, the block's text).
fn runnable(page: &Path) -> Vec<(usize, String)> {
    let text = std::fs::read_to_string(page).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i + 1 < lines.len() {
        if lines[i].trim() == "<!-- runnable -->" && lines[i + 1].trim() == "```sh" {
            let end = (i + 2..lines.len()).find(|&j| lines[j].trim() == "```").expect("a closed block");
            out.push((i + 2, lines[i + 2..end].join("\n")));
            i = end;
        }
        i += 1;
    }
    out
}

fn pages() -> Vec<PathBuf> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut pages = vec![root.join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    pages.extend(docs);
    pages
}

#[test]
fn the_runnable_examples_run() {
    let fixture = common::fixture();
    let (_server, port) = common::spawn_server(&common::overrides(&fixture.root), &fixture.root);
    let bin = env!("CARGO_BIN_EXE_cyclesafe");
    // The command line's examples read the fixture's artifacts and store, as the server does.
    let examples = tempfile::tempdir().unwrap();
    let config = examples.path().join("examples.toml");
    let [artifacts, store] = [fixture.root.join("artifacts"), fixture.root.join("store.sqlite")];
    let text = format!(
        "[artifacts]\ndir = {:?}\n[store]\nurl = \"sqlite://{}\"\n",
        artifacts.display().to_string(),
        store.display()
    );
    std::fs::write(&config, text).unwrap();
    let mut ran = 0;
    for page in pages() {
        for (line, block) in runnable(&page) {
            let script = block
                .replace("localhost:8080", &format!("127.0.0.1:{port}"))
                .replace("127.0.0.1:8080", &format!("127.0.0.1:{port}"))
                .replace("target/release/cyclesafe", bin)
                .replace("curl -s ", "curl -sS --fail-with-body ");
            let out = Command::new("bash")
                .args(["-euo", "pipefail", "-c", &script])
                .current_dir(&fixture.root)
                .env("CYCLESAFE_PROFILE", "quick")
                .env("CYCLESAFE_CONFIG", &config)
                .env_remove("CYCLESAFE_STORE_URL")
                .output()
                .unwrap();
            let where_ = format!("{} line {line}", page.display());
            assert!(
                out.status.success(),
                "{where_}: the example failed\n--- stdout\n{}\n--- stderr\n{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
            ran += 1;
        }
    }
    assert!(ran >= 3, "{ran} runnable examples found: the README's tour and the HTTP walk-through are marked runnable");
}
