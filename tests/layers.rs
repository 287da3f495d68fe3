//! The layers of docs/architecture.md hold: every module imports only what the diagram there
//! draws an arrow to, and every arrow is used (so the picture stays exact). Imports are
//! `crate::<module>` paths, in `use` lines or inline, outside test modules; the Python
//! crate's are `cyclesafe::<module>`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The shells: an arrow from one to `app` lets it use every module below `app` as well.
const SHELLS: [&str; 3] = ["cli", "service", "python"];

/// The arrows of the diagram under "## Layers": `a --> b`, `a --> b & c`, `a -. "x" .-> b`,
/// with node labels (`id["..."]`) dropped.
fn arrows() -> BTreeSet<(String, String)> {
    let doc = std::fs::read_to_string("docs/architecture.md").expect("docs/architecture.md");
    let start = doc.find("```mermaid\nflowchart TD").expect("the layers diagram");
    let body = &doc[start..][..doc[start + 3..].find("```").expect("its end") + 3];
    let id = |node: &str| -> String {
        let node = node.trim();
        node[..node.find('[').unwrap_or(node.len())].trim().to_owned()
    };
    let mut out = BTreeSet::new();
    for line in body.lines().skip(2) {
        // Labels may hold anything; an arrow is outside them.
        let mut plain = String::new();
        let mut depth = 0;
        for c in line.chars() {
            match c {
                '[' => depth += 1,
                ']' => depth -= 1,
                _ if depth > 0 => {}
                _ => plain.push(c),
            }
        }
        let arrow = if let Some(k) = plain.find("-->") {
            Some((k, k + 3))
        } else {
            plain.find("-.").and_then(|k| plain.find(".->").map(|e| (k, e + 3)))
        };
        let Some((from, to)) = arrow else { continue };
        let sources: Vec<String> = plain[..from].split('&').map(id).collect();
        for target in plain[to..].split('&').map(id) {
            for source in &sources {
                out.insert((source.clone(), target.clone()));
            }
        }
    }
    out
}

/// The source files of `dir`, recursively.
fn sources(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The modules `text` names after `prefix` (`crate::` or `cyclesafe::`), outside comments
/// and after the test module cut off.
fn imported(text: &str, prefix: &str) -> BTreeSet<String> {
    // A test module may be shared with other test modules (`pub(crate) mod tests`).
    let cut =
        ["#[cfg(test)]\nmod tests", "#[cfg(test)]\npub(crate) mod tests"].iter().filter_map(|m| text.find(m)).min();
    let code = match cut {
        Some(k) => &text[..k],
        None => text,
    };
    let ident =
        |s: &str| -> String { s.trim_start().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect() };
    let mut out = BTreeSet::new();
    for line in code.lines() {
        // A comment starts at a `//` outside a string literal (`"https://..."` is not one).
        let line = line
            .match_indices("//")
            .find(|(k, _)| line[..*k].matches('"').count() % 2 == 0)
            .map_or(line, |(k, _)| &line[..k]);
        let mut rest = line;
        while let Some(k) = rest.find(prefix) {
            // Not the tail of a longer path (`my_crate::`).
            let before = rest[..k].chars().last();
            rest = &rest[k + prefix.len()..];
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
                continue;
            }
            let names: Vec<String> = match rest.strip_prefix('{') {
                // `use crate::{a::x, b};` on one line: each top-level name.
                Some(group) => group[..group.find('}').expect("a grouped import on one line")]
                    .split(',')
                    .map(ident)
                    .filter(|n| !n.is_empty())
                    .collect(),
                None => vec![ident(rest)],
            };
            assert!(names.iter().all(|n| !n.is_empty()), "an import this reader cannot read: {line}");
            out.extend(names);
        }
    }
    out
}

/// What each module imports, with a file that does it.
fn imports() -> BTreeMap<(String, String), String> {
    let mut files = Vec::new();
    sources(Path::new("src"), &mut files);
    let mut out = BTreeMap::new();
    let mut note = |module: &str, text: &str, prefix: &str, file: &Path| {
        for name in imported(text, prefix) {
            if name != module {
                out.entry((module.to_owned(), name)).or_insert_with(|| file.display().to_string());
            }
        }
    };
    for file in &files {
        let relative = file.strip_prefix("src").unwrap();
        let first = relative.iter().next().unwrap().to_str().unwrap();
        let module = first.strip_suffix(".rs").unwrap_or(first);
        if module == "lib" || module == "main" {
            continue;
        }
        note(module, &std::fs::read_to_string(file).unwrap(), "crate::", file);
    }
    let mut python = Vec::new();
    sources(Path::new("python/src"), &mut python);
    for file in &python {
        note("python", &std::fs::read_to_string(file).unwrap(), "cyclesafe::", file);
    }
    out
}

#[test]
fn every_import_has_an_arrow_and_every_arrow_an_import() {
    let arrows = arrows();
    assert!(arrows.contains(&("app".into(), "reach".into())), "the diagram was read: {arrows:?}");
    let imports = imports();
    let below_app: BTreeSet<&str> = arrows.iter().filter(|(a, _)| a == "app").map(|(_, b)| b.as_str()).collect();
    let allowed = |from: &str, to: &str| {
        arrows.contains(&(from.to_owned(), to.to_owned()))
            || (SHELLS.contains(&from)
                && arrows.contains(&(from.to_owned(), "app".to_owned()))
                && (below_app.contains(to) || !SHELLS.contains(&to) && to != "app"))
    };
    let unlisted: Vec<String> = imports
        .iter()
        .filter(|((from, to), _)| !allowed(from, to))
        .map(|((from, to), file)| format!("{from} -> {to} ({file})"))
        .collect();
    assert!(unlisted.is_empty(), "imports without an arrow in docs/architecture.md: {unlisted:#?}");
    let unused: Vec<String> = arrows
        .iter()
        .filter(|(from, to)| !imports.contains_key(&(from.clone(), to.clone())))
        .map(|(from, to)| format!("{from} -> {to}"))
        .collect();
    assert!(unused.is_empty(), "arrows in docs/architecture.md that no import uses: {unused:#?}");
}

#[test]
fn the_reader_of_imports_sees_use_lines_inline_paths_and_skips_tests_and_comments() {
    let text = "use crate::reach::Grid;\nfn f() { crate::store::jobs::get(); my_crate::nav::x(); }\n\
                // crate::eval in a comment\n#[cfg(test)]\nmod tests {\n    use crate::config::Config;\n}\n";
    let names = imported(text, "crate::");
    assert_eq!(names, ["reach", "store"].map(String::from).into_iter().collect());
    let grouped = "use crate::{nav::Episode, eval};\nlet url = \"https://x\"; crate::data::f(); // crate::plot\n";
    let names = imported(grouped, "crate::");
    assert_eq!(names, ["data", "eval", "nav"].map(String::from).into_iter().collect());
    let shared = "use crate::reach::Grid;\n#[cfg(test)]\npub(crate) mod tests {\n    use crate::app::x;\n}\n";
    assert_eq!(imported(shared, "crate::"), ["reach"].map(String::from).into_iter().collect());
}
