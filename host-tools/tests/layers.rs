//! The layers of both crates, as `ARCHITECTURE.md` draws them: every
//! top-level module may use only the modules listed before it. Read from
//! the sources (`crate::module` paths, `use crate::{a, b}` groups, and in
//! the host crate's binary and tests nothing else), so a new dependency
//! that goes up a layer, or a cycle, fails here with the offending file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The kernel's modules, bottom first.
const KERNEL: &[&str] = &[
    "error",
    "geometry",
    "crc",
    "quant",
    "channel",
    "coverage",
    "scene",
    "kinematics",
    "raster",
    "arch",
    "ops",
    "blob",
    "eom",
    "model",
];

/// The host tools' modules, bottom first; `cli` is on top and nothing uses it.
const HOST: &[&str] = &[
    "io", "signing", "render", "data", "flags", "eval", "float", "quantize", "firmware", "cli",
];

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

/// Source without comments (a doc link is not a dependency).
fn code(text: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let Some(start) = rest.find("/*") {
        out.push_str(&rest[..start]);
        rest = rest[start..].find("*/").map_or("", |end| &rest[start + end + 2..]);
    }
    out.push_str(rest);
    out.lines()
        .map(|l| l.find("//").map_or(l, |at| &l[..at]))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The crate modules `text` names: `crate::m` and the heads of `use crate::{m::x, n}`.
fn named_modules(text: &str, modules: &[&str]) -> Vec<String> {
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
        found.extend(heads.into_iter().filter(|h| modules.contains(h)).map(String::from));
        rest = after;
    }
    found
}

/// Every use of a module at or above the user's own layer, as `file: user -> used`.
fn violations(src: &Path, layers: &[&str]) -> (Vec<String>, BTreeMap<String, Vec<String>>) {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    let rank = |m: &str| layers.iter().position(|&l| l == m);
    let mut bad = Vec::new();
    let mut graph: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for file in &files {
        let Some(user) = module_of(src, file) else { continue };
        let Some(user_rank) = rank(&user) else {
            bad.push(format!("{}: module `{user}` is in no layer", file.display()));
            continue;
        };
        for used in named_modules(&code(&std::fs::read_to_string(file).unwrap()), layers) {
            if used == user {
                continue;
            }
            let deps = graph.entry(user.clone()).or_default();
            if !deps.contains(&used) {
                deps.push(used.clone());
            }
            if rank(&used).is_some_and(|r| r > user_rank) {
                bad.push(format!("{}: `{user}` uses `{used}`, a layer above it", file.display()));
            }
        }
    }
    (bad, graph)
}

fn check(src: &Path, layers: &[&str]) {
    let (bad, graph) = violations(src, layers);
    assert!(bad.is_empty(), "{}\nthe graph: {graph:#?}", bad.join("\n"));
    // The reader is not vacuous: the top layer uses something below it.
    let top = layers.last().unwrap();
    assert!(graph.get(*top).is_some_and(|d| !d.is_empty()), "{graph:#?}");
}

#[test]
fn the_kernels_modules_use_only_the_layers_below_them() {
    check(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../src"), KERNEL);
}

#[test]
fn the_host_tools_modules_use_only_the_layers_below_them() {
    check(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"), HOST);
}

#[test]
fn a_use_of_a_higher_layer_is_caught() {
    let text = code("use crate::{io, cli::Cli};\n// crate::float in a comment\nfn f() { crate::eval::x(); }");
    assert_eq!(named_modules(&text, HOST), ["io", "cli", "eval"]);
}
