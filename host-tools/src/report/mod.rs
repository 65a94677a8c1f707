//! The published figures: committed results and the tables rendered from
//! them into the documents.
//!
//! Every figure a document publishes comes from a JSON file in `results/`
//! ([`Record`]): the output of one command of `scripts/results.sh`, kept
//! with that command and the digests of the shipped weights it read. The
//! documents hold the tables between markers,
//!
//! ```text
//! <!-- results: VIEW RESULT... -->
//! ...rendered...
//! <!-- /results -->
//! ```
//!
//! and [`refresh`] renders each view ([`views::render`]) from the results
//! it names, so a
//! table can never drift from what was measured: `eomap report` fails on a
//! table that differs from its records, `eomap report --write` rewrites it.

pub mod views;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The folder of committed results, under the repository root.
pub const RESULTS_DIR: &str = "results";
/// The script whose `record` lines made every result.
pub const SCRIPT: &str = "scripts/results.sh";
/// The shipped int8 blob and float weights every result names by digest.
pub const SHIPPED_BLOB: &str = "weights/eomap-int8.bin";
/// See [`SHIPPED_BLOB`].
pub const SHIPPED_WEIGHTS: &str = "weights/eomap-f32.safetensors";
/// The pictures drawn from a result: the path and the frontier result it draws.
pub const PICTURES: [(&str, &str); 1] = [("docs/frontier.svg", "simulated-frontier")];

/// The documents whose markers are rendered, beside every `docs/*.md`
/// (`docs/log/`, the history, is never rendered: it keeps what it said).
pub const DOCUMENTS: [&str; 2] = ["README.md", "weights/MODEL.md"];

const OPEN: &str = "<!-- results: ";
const CLOSE: &str = "<!-- /results -->";

/// One committed result: a command's output and where it came from.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Record {
    /// The command, as `scripts/results.sh` writes it (`OUT` for its output folder).
    pub command: String,
    /// SHA-256 of [`SHIPPED_BLOB`] when the command ran.
    pub blob_sha256: String,
    /// SHA-256 of [`SHIPPED_WEIGHTS`] when the command ran.
    pub weights_sha256: String,
    /// What the command wrote (`frontier.json`, `check --json`, `firmware --json`).
    pub output: serde_json::Value,
}

/// SHA-256 of a file, lower-case hex.
pub fn sha256_of(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect())
}

/// Keeps a command's output as `results/NAME.json` under `root`, with the
/// command and the digests of the shipped files.
pub fn record(root: &Path, name: &str, command: &str, output: &Path) -> Result<PathBuf> {
    if name.is_empty()
        || !name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-')
    {
        bail!("a result's name is lower-case letters, digits and '-', not {name:?}");
    }
    let text = std::fs::read_to_string(output).with_context(|| format!("cannot read {}", output.display()))?;
    let record = Record {
        command: command.to_string(),
        blob_sha256: sha256_of(&root.join(SHIPPED_BLOB))?,
        weights_sha256: sha256_of(&root.join(SHIPPED_WEIGHTS))?,
        output: serde_json::from_str(&text).with_context(|| format!("{} is not JSON", output.display()))?,
    };
    let path = root.join(RESULTS_DIR).join(format!("{name}.json"));
    crate::io::write_bytes(&path, (serde_json::to_string_pretty(&record)? + "\n").as_bytes())?;
    Ok(path)
}

/// Every committed result under `root`, by name.
pub fn read_all(root: &Path) -> Result<BTreeMap<String, Record>> {
    let dir = root.join(RESULTS_DIR);
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(&dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let path = entry?.path();
        let (Some(name), Some("json")) = (
            path.file_stem().and_then(|s| s.to_str()),
            path.extension().and_then(|s| s.to_str()),
        ) else {
            continue;
        };
        let text = std::fs::read_to_string(&path)?;
        let record: Record = serde_json::from_str(&text).with_context(|| format!("{} is no result", path.display()))?;
        out.insert(name.to_string(), record);
    }
    Ok(out)
}

/// A document with every marked table rendered anew from `records`.
pub fn refresh(text: &str, records: &BTreeMap<String, Record>) -> Result<String> {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(at) = rest.find(OPEN) {
        let (before, from) = rest.split_at(at);
        out.push_str(before);
        let line_end = from.find('\n').context("a results marker is the last line")?;
        let open_line = &from[..line_end];
        let view = open_line
            .strip_prefix(OPEN)
            .and_then(|v| v.strip_suffix(" -->"))
            .with_context(|| format!("a marker is `{OPEN}VIEW -->`, not `{open_line}`"))?;
        let body = &from[line_end + 1..];
        let close = body
            .find(CLOSE)
            .with_context(|| format!("the table of `{view}` has no `{CLOSE}`"))?;
        out.push_str(open_line);
        out.push('\n');
        out.push_str(&views::render(view, records).with_context(|| format!("view `{view}`"))?);
        out.push_str(CLOSE);
        rest = &body[close + CLOSE.len()..];
    }
    out.push_str(rest);
    Ok(out)
}

/// The documents under `root` whose tables differ from what the records
/// render, and the [`PICTURES`] that differ from what they draw (with
/// `write`, rewritten instead). Returns the stale paths.
pub fn check_documents(root: &Path, write: bool) -> Result<Vec<String>> {
    let records = read_all(root)?;
    let mut stale = Vec::new();
    for (picture, name) in PICTURES {
        let record = records
            .get(name)
            .with_context(|| format!("{picture} draws results/{name}.json, which is missing"))?;
        let frontier: crate::eval::frontier::FrontierReport = serde_json::from_value(record.output.clone())?;
        let fresh = crate::eval::frontier::plot_svg(&frontier.curves)?;
        let path = root.join(picture);
        if std::fs::read_to_string(&path).ok().as_deref() != Some(fresh.as_str()) {
            stale.push(picture.to_string());
            if write {
                crate::io::write_bytes(&path, fresh.as_bytes())?;
            }
        }
    }
    for doc in documents(root)? {
        let path = root.join(&doc);
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let fresh = refresh(&text, &records).with_context(|| doc.to_string())?;
        if fresh != text {
            stale.push(doc.clone());
            if write {
                crate::io::write_bytes(&path, fresh.as_bytes())?;
            }
        }
    }
    Ok(stale)
}

/// [`DOCUMENTS`] and every `docs/*.md`, relative to `root`.
pub fn documents(root: &Path) -> Result<Vec<String>> {
    let mut out: Vec<String> = DOCUMENTS.iter().map(|d| d.to_string()).collect();
    let mut docs: Vec<String> = std::fs::read_dir(root.join("docs"))?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".md"))
        .map(|n| format!("docs/{n}"))
        .collect();
    docs.sort();
    out.extend(docs);
    Ok(out)
}

/// Each `record NAME FILE ARGS...` line of the results script: the name
/// and the command it records (`eomap ARGS...`).
pub fn script_commands(script: &str) -> BTreeMap<String, String> {
    script
        .lines()
        .filter_map(|line| {
            let mut words = line.trim().strip_prefix("record ")?.splitn(3, ' ');
            let (name, _file, args) = (words.next()?, words.next()?, words.next()?);
            Some((name.to_string(), format!("eomap {args}")))
        })
        .collect()
}

/// What no longer matches between the committed results and the shipped
/// files or the script: a result whose command the script does not run,
/// a `record` line without its result, a digest of other weights.
pub fn provenance_problems(root: &Path) -> Result<Vec<String>> {
    let records = read_all(root)?;
    let script = std::fs::read_to_string(root.join(SCRIPT))?;
    let commands = script_commands(&script);
    let (blob, weights) = (
        sha256_of(&root.join(SHIPPED_BLOB))?,
        sha256_of(&root.join(SHIPPED_WEIGHTS))?,
    );
    let mut problems = Vec::new();
    for (name, r) in &records {
        match commands.get(name) {
            None => problems.push(format!("results/{name}.json: {SCRIPT} has no `record {name}` line")),
            Some(c) if *c != r.command => problems.push(format!(
                "results/{name}.json was made by `{}`, but {SCRIPT} runs `{c}`",
                r.command
            )),
            Some(_) => {}
        }
        if r.blob_sha256 != blob {
            problems.push(format!("results/{name}.json read another {SHIPPED_BLOB}"));
        }
        if r.weights_sha256 != weights {
            problems.push(format!("results/{name}.json read other {SHIPPED_WEIGHTS}"));
        }
    }
    for name in commands.keys().filter(|n| !records.contains_key(*n)) {
        problems.push(format!("{SCRIPT} records {name}, but results/{name}.json is missing"));
    }
    Ok(problems)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_script_lines_name_their_commands() {
        let script = "set -e\nrecord sim OUT/f.json frontier --data OUT/r --out OUT/f\n  record fw OUT/fw.json firmware --json OUT/fw.json\n# record nothing\n";
        let c = script_commands(script);
        assert_eq!(c.len(), 2);
        assert_eq!(c["sim"], "eomap frontier --data OUT/r --out OUT/f");
        assert_eq!(c["fw"], "eomap firmware --json OUT/fw.json");
    }

    #[test]
    fn a_marker_without_its_end_or_view_is_an_error() {
        let none = BTreeMap::new();
        assert_eq!(refresh("no markers\n", &none).unwrap(), "no markers\n");
        assert!(refresh("<!-- results: x -->\nno end\n", &none).is_err());
        assert!(refresh("<!-- results: x\n<!-- /results -->\n", &none).is_err());
        // A view of no record is an error, not an empty table.
        assert!(refresh("<!-- results: unknown -->\n<!-- /results -->\n", &none).is_err());
    }
}
