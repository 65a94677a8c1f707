//! Splits of recorded traffic by scenario (`data/real-splits.toml`): each
//! scenario's role, so that training, calibration, decisions and reports
//! never share a scenario and no window of one scenario straddles two roles.

use anyhow::{bail, Context, Result};
use serde::Deserialize;
use std::path::Path;

/// The roles a scenario can have.
pub const ROLES: [&str; 4] = ["train", "calibration", "decision", "report"];

/// One scenario's entry.
#[derive(Clone, Debug, Deserialize, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct Entry {
    /// The scenario's path under the recorded traffic's root (a file, or an
    /// Argoverse 2 log or scenario directory).
    pub path: String,
    /// Its source (`womd`, `nuscenes`, `av2`, `commonroad`).
    pub source: String,
    /// Its role (one of [`ROLES`]).
    pub role: String,
}

/// A splits file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Splits {
    /// Every scenario, once.
    pub scenario: Vec<Entry>,
}

impl Splits {
    /// Reads and checks a splits file: known roles, each path once.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let splits: Splits = toml::from_str(&text).with_context(|| format!("{}: not a splits file", path.display()))?;
        let mut seen = std::collections::HashSet::new();
        for e in &splits.scenario {
            if !ROLES.contains(&e.role.as_str()) {
                bail!(
                    "{}: {} has role `{}`, not one of {}",
                    path.display(),
                    e.path,
                    e.role,
                    ROLES.join(", ")
                );
            }
            if !seen.insert(e.path.as_str()) {
                bail!("{}: {} is named twice: a scenario has one role", path.display(), e.path);
            }
        }
        Ok(splits)
    }

    /// The entry of an input path: the one whose path the input's ends with.
    pub fn entry_of(&self, input: &Path) -> Option<&Entry> {
        self.scenario.iter().find(|e| input.ends_with(&e.path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_committed_splits_give_every_source_a_report_part_and_one_role_each() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/real-splits.toml");
        let splits = Splits::read(&file).unwrap();
        assert_eq!(splits.scenario.len(), 84);
        for source in ["womd", "nuscenes", "av2", "commonroad"] {
            assert!(
                splits.scenario.iter().any(|e| e.source == source && e.role == "report"),
                "{source} has no report part"
            );
        }
        let e = splits
            .entry_of(Path::new(
                "/x/real/av2/sensor_logs/7fab2350-7eaf-3b7e-a39d-6937a4c1bede",
            ))
            .unwrap();
        assert_eq!(e.source, "av2");
        assert!(splits.entry_of(Path::new("/x/real/av2/sensor_logs")).is_none());
        let dir = tempfile::tempdir().unwrap();
        let twice = dir.path().join("s.toml");
        let one = "[[scenario]]\npath = \"a.xml\"\nsource = \"commonroad\"\nrole = \"train\"\n";
        std::fs::write(&twice, format!("{one}{one}")).unwrap();
        assert!(format!("{:#}", Splits::read(&twice).unwrap_err()).contains("named twice"));
        std::fs::write(&twice, one.replace("train", "test")).unwrap();
        assert!(format!("{:#}", Splits::read(&twice).unwrap_err()).contains("role `test`"));
    }
}
