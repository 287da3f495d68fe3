//! The front page and the manual stay true: every relative link and every picture they name
//! exists, and the README stays a front page (at most 200 lines).

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The README and every page of the manual.
fn pages() -> Vec<PathBuf> {
    let mut pages = vec![root().join("README.md"), root().join("CHANGELOG.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root().join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    pages.extend(docs);
    pages
}

/// The text outside fenced code blocks.
fn prose(text: &str) -> String {
    let mut out = String::new();
    let mut fenced = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        } else if !fenced {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

/// The targets of the markdown links and pictures `[text](target)` in `text`.
fn targets(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("](") {
        let after = &rest[i + 2..];
        let end = after.find([')', ' ']).unwrap_or(after.len());
        out.push(after[..end].to_owned());
        rest = &after[end..];
    }
    out
}

#[test]
fn every_relative_link_and_picture_exists() {
    let mut checked = 0;
    let mut missing = Vec::new();
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap_or_else(|e| panic!("{}: {e}", page.display()));
        for target in targets(&prose(&text)) {
            if target.starts_with("http://") || target.starts_with("https://") || target.starts_with('#') {
                continue;
            }
            let path = target.split('#').next().unwrap_or_default();
            let resolved = page.parent().unwrap_or(Path::new(".")).join(path);
            checked += 1;
            if !resolved.exists() {
                missing.push(format!("{}: {target}", page.strip_prefix(root()).unwrap_or(&page).display()));
            }
        }
    }
    assert!(missing.is_empty(), "links to nothing:\n{}", missing.join("\n"));
    assert!(checked > 30, "only {checked} links found: is the link pattern still right?");
}

#[test]
fn the_readme_is_a_front_page() {
    let text = std::fs::read_to_string(root().join("README.md")).unwrap();
    let lines = text.lines().count();
    assert!(lines <= 200, "README.md has {lines} lines: the front page holds at most 200, the rest goes to docs/");
    // The two commands are on its first screen.
    let first_screen: String = text.lines().take(40).collect::<Vec<_>>().join("\n");
    assert!(first_screen.contains("bash scripts/run.sh") && first_screen.contains("bash scripts/test.sh"));
}

#[test]
fn the_link_pattern_finds_links_and_skips_code() {
    let text = "see [the model](docs/model.md) and ![a picture](docs/figures/x.png).\n```\n[not](a-link)\n```\n";
    assert_eq!(targets(&prose(text)), vec!["docs/model.md", "docs/figures/x.png"]);
}

/// The command line's reference page, as the binary's own definitions give it.
fn cli_reference() -> String {
    let options = clap_markdown::MarkdownOptions::new()
        .title("The command line: every command and option".to_owned())
        .show_footer(false);
    let generated = clap_markdown::help_markdown_custom::<cyclesafe::cli::Cli>(&options);
    format!(
        "<!-- Generated from the clap definitions by tests/docs.rs; do not edit. Regenerate with\n     CYCLESAFE_UPDATE_DOCS=1 cargo test --test docs. What the commands are for: cli.md. -->\n\n{}",
        generated.trim_end()
    ) + "\n"
}

#[test]
fn the_command_line_page_is_what_the_binary_parses() {
    let path = root().join("docs/cli-reference.md");
    let want = cli_reference();
    if std::env::var_os("CYCLESAFE_UPDATE_DOCS").is_some() {
        std::fs::write(&path, &want).unwrap();
    }
    let have = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        have == want,
        "docs/cli-reference.md differs from the binary's commands: regenerate it with CYCLESAFE_UPDATE_DOCS=1 cargo test --test docs"
    );
    assert!(want.contains("## `cyclesafe scene`") && want.contains("--cyclist"), "the page names the commands");
}
