//! The layers of both crates, written once: `ARCHITECTURE.md`'s tables. A
//! top-level module may use only the modules listed before it, and each
//! row's "uses" column must name exactly the modules it uses. Read from the
//! sources (`crate::module` paths, `use crate::{a, b}` groups, an item the
//! crate root re-exports counted as its own module's; unit tests left out;
//! in the host crate's binary and tests nothing else), so a new dependency that goes up
//! a layer, a cycle, or a "uses" column out of date fails here with the
//! offending file. `cargo test -p eomap-tools --test layers -- --nocapture`
//! prints the graph.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// One row of a layer table: the module and what its "uses" column names
/// (`None`: "everything", the top layer).
struct Row {
    module: String,
    uses: Option<BTreeSet<String>>,
}

/// The rows of `ARCHITECTURE.md`'s table under `heading`, bottom first.
fn layer_table(heading: &str) -> Vec<Row> {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../ARCHITECTURE.md")).unwrap();
    let at = text
        .find(heading)
        .unwrap_or_else(|| panic!("ARCHITECTURE.md has no `{heading}`"));
    let name = |cell: &str| cell.trim().trim_matches('`').trim_end_matches('/').to_string();
    text[at..]
        .lines()
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .skip(2) // the header and the rule
        .map(|line| {
            let cells: Vec<&str> = line.trim_matches('|').split('|').collect();
            let uses = cells.last().unwrap().trim();
            Row {
                module: name(cells[0]),
                uses: match uses {
                    "everything" => None,
                    "—" => Some(BTreeSet::new()),
                    list => Some(list.split(',').map(name).collect()),
                },
            }
        })
        .collect()
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The top-level module a source file belongs to (`None` for the crate root and `main.rs`).
fn module_of(src: &Path, file: &Path) -> Option<String> {
    let rel = file.strip_prefix(src).unwrap();
    let first = rel.components().next()?.as_os_str().to_str()?.to_string();
    let name = first.strip_suffix(".rs").unwrap_or(&first).to_string();
    (name != "lib" && name != "main").then_some(name)
}

/// Source without comments (a doc link is not a dependency) and without its
/// unit tests (from the first `#[cfg(test)]` or `#[cfg(all(test` line on:
/// a module's tests may use a higher layer to check it against).
fn code(text: &str) -> String {
    let end = text
        .lines()
        .scan(0, |at, line| {
            let start = *at;
            *at += line.len() + 1;
            Some((start, line.trim_start()))
        })
        .find(|(_, l)| l.starts_with("#[cfg(test)]") || l.starts_with("#[cfg(all(test"))
        .map_or(text.len(), |(start, _)| start);
    // Line comments first, so that a `/*` inside one (`docs/*.md`) opens nothing.
    let text: String = text[..end]
        .lines()
        .map(|l| l.find("//").map_or(l, |at| &l[..at]))
        .collect::<Vec<_>>()
        .join("\n");
    let mut out = String::new();
    let mut rest = text.as_str();
    while let Some(start) = rest.find("/*") {
        out.push_str(&rest[..start]);
        rest = rest[start..].find("*/").map_or("", |end| &rest[start + end + 2..]);
    }
    out.push_str(rest);
    out
}

/// The items the crate root re-exports (`pub use module::{A, B}`), by the module they come from.
fn root_reexports(root: &str) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    for statement in code(root).split(';') {
        let Some(path) = statement.trim().strip_prefix("pub use ") else {
            continue;
        };
        let Some((module, items)) = path.split_once("::") else {
            continue;
        };
        let items = items.trim().trim_start_matches('{').trim_end_matches('}');
        for item in items.split(',') {
            let item = item.split(" as ").last().unwrap_or("").trim();
            if !item.is_empty() && !item.contains("::") {
                out.insert(item.to_string(), module.trim().to_string());
            }
        }
    }
    out
}

/// The crate modules `text` names: `crate::m` and the heads of `use crate::{m::x, n}`,
/// an item of `reexports` counted as its module.
fn named_modules(text: &str, modules: &[&str], reexports: &BTreeMap<String, String>) -> Vec<String> {
    let mut found = Vec::new();
    let mut rest = text;
    while let Some(at) = rest.find("crate::") {
        let after = &rest[at + "crate::".len()..];
        let heads: Vec<&str> = if let Some(group) = after.strip_prefix('{') {
            // Top-level items of the group only.
            let (mut depth, mut start, mut items) = (0, 0, Vec::new());
            for (i, ch) in group.char_indices() {
                match ch {
                    '{' => depth += 1,
                    '}' if depth == 0 => {
                        items.push(&group[start..i]);
                        break;
                    }
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        items.push(&group[start..i]);
                        start = i + 1;
                    }
                    _ => {}
                }
            }
            items
                .into_iter()
                .map(|item| item.trim().split("::").next().unwrap_or("").trim())
                .collect()
        } else {
            vec![after
                .split(|c: char| !c.is_alphanumeric() && c != '_')
                .next()
                .unwrap_or("")]
        };
        for head in heads {
            let module = reexports.get(head).map_or(head, String::as_str);
            if modules.contains(&module) {
                found.push(module.to_string());
            }
        }
        rest = after;
    }
    found
}

/// Every module's uses, read from the sources under `src`; and every file
/// whose module is in no layer.
fn uses(src: &Path, modules: &[&str]) -> (BTreeMap<String, BTreeSet<String>>, Vec<String>) {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    let root = ["lib.rs", "main.rs"]
        .iter()
        .find_map(|f| std::fs::read_to_string(src.join(f)).ok())
        .unwrap_or_default();
    let reexports = root_reexports(&root);
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut homeless = Vec::new();
    for file in &files {
        let Some(user) = module_of(src, file) else { continue };
        if !modules.contains(&user.as_str()) {
            homeless.push(format!("{}: module `{user}` is in no layer", file.display()));
            continue;
        }
        let deps = graph.entry(user.clone()).or_default();
        for used in named_modules(&code(&std::fs::read_to_string(file).unwrap()), modules, &reexports) {
            if used != user {
                deps.insert(used);
            }
        }
    }
    (graph, homeless)
}

/// What breaks the table's rules: a use of a layer at or above the user's,
/// and a "uses" column that names other modules than the sources use.
fn problems(rows: &[Row], graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    let rank = |m: &str| rows.iter().position(|r| r.module == m);
    let mut bad = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        let used = graph.get(&row.module).cloned().unwrap_or_default();
        for u in &used {
            if rank(u).is_some_and(|r| r >= i) {
                bad.push(format!("`{}` uses `{u}`, a layer at or above it", row.module));
            }
        }
        if let Some(listed) = &row.uses {
            if *listed != used {
                bad.push(format!(
                    "ARCHITECTURE.md says `{}` uses {listed:?}; the sources: {used:?}",
                    row.module
                ));
            }
        }
    }
    bad
}

fn check(src: &Path, heading: &str) {
    let rows = layer_table(heading);
    let modules: Vec<&str> = rows.iter().map(|r| r.module.as_str()).collect();
    let (graph, homeless) = uses(src, &modules);
    println!("{heading}:");
    for (m, deps) in &graph {
        println!("  {m} -> {}", deps.iter().cloned().collect::<Vec<_>>().join(", "));
    }
    let mut bad = homeless;
    bad.extend(problems(&rows, &graph));
    assert!(bad.is_empty(), "{}", bad.join("\n"));
    // The reader is not vacuous: the top layer uses something below it.
    assert!(
        graph.get(*modules.last().unwrap()).is_some_and(|d| !d.is_empty()),
        "{graph:#?}"
    );
}

#[test]
fn the_kernels_modules_use_only_the_layers_below_them() {
    check(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../src"),
        "## The kernel, bottom to top",
    );
}

#[test]
fn the_host_tools_modules_use_only_the_layers_below_them() {
    check(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("src"),
        "## The host tools, bottom to top",
    );
}

#[test]
fn a_use_of_a_higher_layer_or_through_a_reexport_is_caught() {
    let host = ["io", "eval", "cli"];
    let none = BTreeMap::new();
    let text = code("use crate::{io, cli::Cli};\n// crate::float in a comment\nfn f() { crate::eval::x(); }");
    assert_eq!(named_modules(&text, &host, &none), ["io", "cli", "eval"]);
    // The kernel's root re-exports `error::Error`: `crate::Error` is a use of `error`.
    let reexports = root_reexports("pub mod error;\npub use error::Error;\npub use eom::{Eom, Verdict as V};\n");
    assert_eq!(reexports["Error"], "error");
    assert_eq!(reexports["V"], "eom");
    let text = code("use crate::Error;\nfn f() -> crate::V {}");
    assert_eq!(named_modules(&text, &["error", "eom"], &reexports), ["error", "eom"]);
    // A table that lists too much, or too little, or a use going up, is caught.
    let rows = |uses: &[&str]| {
        vec![
            Row {
                module: "io".into(),
                uses: Some(BTreeSet::new()),
            },
            Row {
                module: "eval".into(),
                uses: Some(uses.iter().map(|s| s.to_string()).collect()),
            },
        ]
    };
    let graph: BTreeMap<String, BTreeSet<String>> = [("eval".to_string(), ["io".to_string()].into())].into();
    assert!(problems(&rows(&["io"]), &graph).is_empty());
    assert_eq!(problems(&rows(&[]), &graph).len(), 1);
    assert_eq!(problems(&rows(&["io", "data"]), &graph).len(), 1);
    let up: BTreeMap<String, BTreeSet<String>> = [("io".to_string(), ["eval".to_string()].into())].into();
    assert!(problems(&rows(&[]), &up).iter().any(|p| p.contains("at or above")));
}
