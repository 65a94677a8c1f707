//! The published figures are the committed results: every rendered table
//! equals what `results/` renders to, and every result names the shipped
//! weights and a command `scripts/results.sh` runs.

use eomap_tools::report;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn every_rendered_table_matches_the_committed_results() {
    let stale = report::check_documents(&root(), false).unwrap();
    assert!(
        stale.is_empty(),
        "tables differ from results/ in {stale:?}: run `cargo run --release -p eomap-tools -- report --write` \
         (or `bash scripts/results.sh` to measure them anew)"
    );
}

#[test]
fn every_result_names_the_shipped_files_and_a_command_the_script_runs() {
    let problems = report::provenance_problems(&root()).unwrap();
    assert!(
        problems.is_empty(),
        "{}\n(run `bash scripts/results.sh` after changing the shipped weights or a command)",
        problems.join("\n")
    );
}

/// A copy of the repository's results and documents in a temporary folder.
fn copy_of_the_repository() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let root = root();
    let mut files: Vec<String> = report::documents(&root).unwrap();
    files.extend([report::SCRIPT, report::SHIPPED_BLOB, report::SHIPPED_WEIGHTS].map(String::from));
    files.extend(report::PICTURES.map(|(p, _)| p.to_string()));
    for entry in std::fs::read_dir(root.join(report::RESULTS_DIR)).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        files.push(format!("{}/{name}", report::RESULTS_DIR));
    }
    for f in files {
        let to = dir.path().join(&f);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(root.join(&f), &to).unwrap();
    }
    dir
}

#[test]
fn a_hand_edited_table_is_caught_and_write_restores_it() {
    let dir = copy_of_the_repository();
    let readme = dir.path().join("README.md");
    let text = std::fs::read_to_string(&readme).unwrap();
    let open = text.find("<!-- results: ").expect("README renders a table");
    // The last digit of the first table's first row (after the marker, the header and the rule).
    let row_start = open + text[open..].match_indices('\n').nth(2).unwrap().0 + 1;
    let row_end = row_start + text[row_start..].find('\n').unwrap();
    let digit = row_start + text[row_start..row_end].rfind(|c: char| c.is_ascii_digit()).unwrap();
    let mut edited = text.clone();
    let new = if &text[digit..=digit] == "7" { "3" } else { "7" };
    edited.replace_range(digit..=digit, new);
    std::fs::write(&readme, &edited).unwrap();
    assert_eq!(report::check_documents(dir.path(), false).unwrap(), ["README.md"]);
    assert_eq!(report::check_documents(dir.path(), true).unwrap(), ["README.md"]);
    assert_eq!(std::fs::read_to_string(&readme).unwrap(), text);
    assert!(report::check_documents(dir.path(), false).unwrap().is_empty());
}

#[test]
fn other_weights_or_another_command_are_caught() {
    let dir = copy_of_the_repository();
    assert!(report::provenance_problems(dir.path()).unwrap().is_empty());
    // The shipped blob changes: every result read another one.
    let blob = dir.path().join(report::SHIPPED_BLOB);
    let mut bytes = std::fs::read(&blob).unwrap();
    bytes[100] ^= 1;
    std::fs::write(&blob, bytes).unwrap();
    let problems = report::provenance_problems(dir.path()).unwrap();
    assert!(
        !problems.is_empty() && problems.iter().all(|p| p.contains("read another")),
        "{problems:?}"
    );
    std::fs::copy(root().join(report::SHIPPED_BLOB), &blob).unwrap();
    // The script runs another command than the one a result recorded.
    let script = dir.path().join(report::SCRIPT);
    let text = std::fs::read_to_string(&script).unwrap();
    std::fs::write(&script, text.replace("--scenes 8 --json", "--scenes 9 --json")).unwrap();
    let problems = report::provenance_problems(dir.path()).unwrap();
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(problems[0].contains("firmware"), "{problems:?}");
}
