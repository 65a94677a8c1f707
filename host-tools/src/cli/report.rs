//! `eomap report`: the documents' tables against the committed results.

use crate::report;
use anyhow::{bail, Result};
use clap::Args;
use std::path::PathBuf;

/// Check (or with `--write` rewrite) every table the documents render from
/// `results/`; with `--record`, keep a command's output there first.
#[derive(Args, Clone, Debug)]
pub struct ReportArgs {
    /// Rewrite the tables that differ from what the results render.
    #[arg(long)]
    pub write: bool,
    /// Keep FILE as `results/NAME.json` with --command and the shipped files' digests
    /// (what `scripts/results.sh` calls after each command).
    #[arg(long, value_name = "NAME", requires_all = ["from", "command"])]
    pub record: Option<String>,
    /// The output to keep (with --record).
    #[arg(long, value_name = "FILE")]
    pub from: Option<PathBuf>,
    /// The command that wrote it, as the script writes it (with --record).
    #[arg(long)]
    pub command: Option<String>,
    /// The repository's root [default: this source tree].
    #[arg(long)]
    pub root: Option<PathBuf>,
}

impl ReportArgs {
    /// Whether every table matches its results (always, after `--write`).
    pub fn run(&self) -> Result<bool> {
        let root = self
            .root
            .clone()
            .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/..")));
        if let (Some(name), Some(from), Some(command)) = (&self.record, &self.from, &self.command) {
            let path = report::record(&root, name, command, from)?;
            println!("kept {} as {}", from.display(), path.display());
            return Ok(true);
        }
        let problems = report::provenance_problems(&root)?;
        for p in &problems {
            println!("{p}");
        }
        let stale = report::check_documents(&root, self.write)?;
        match (self.write, stale.is_empty()) {
            (_, true) => println!("every table matches results/"),
            (true, false) => println!("rewrote the tables of {}", stale.join(", ")),
            (false, false) => println!(
                "tables differ from results/ in {}: run `eomap report --write`",
                stale.join(", ")
            ),
        }
        if !problems.is_empty() && self.write {
            bail!("the results do not match the shipped files or scripts/results.sh: run it again");
        }
        Ok(problems.is_empty() && (self.write || stale.is_empty()))
    }
}
