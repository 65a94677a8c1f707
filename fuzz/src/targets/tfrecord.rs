//! TFRecord framing, then the `Scenario` protobuf and its conversion.

use crate::{Outcome, Rng, Target};
use eomap_tools::data::import::womd::{decode_scenario, masked_crc, Records};
use std::path::PathBuf;

/// The shared WOMD scenario, where [`eomap_tools::shared_data_candidates`] finds it.
pub fn womd_path() -> Option<PathBuf> {
    eomap_tools::shared_data_candidates("womd/motion_data_one_scenario.tfrecord")
        .into_iter()
        .find(|p| p.exists())
}

/// `Records` → `decode_scenario` (prost, then the conversion to a world
/// scene) → the samples of every present step.
pub struct TfRecordTarget {
    seeds: Vec<Vec<u8>>,
}

impl TfRecordTarget {
    /// Seeds: the real scenario; `Err` says why there is none.
    pub fn new() -> Result<Self, String> {
        let path = womd_path().ok_or("the shared WOMD scenario (shared/data/womd) is not present")?;
        let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(Self { seeds: vec![bytes] })
    }
}

impl Target for TfRecordTarget {
    fn name(&self) -> &'static str {
        "tfrecord"
    }
    fn seeds(&self) -> &[Vec<u8>] {
        &self.seeds
    }
    fn hot(&self, input: &[u8]) -> Vec<std::ops::Range<usize>> {
        // The record header and the protobuf's first fields.
        vec![0..input.len().min(4096)]
    }
    fn fix_up(&self, input: &mut Vec<u8>, rng: &mut Rng) {
        // Repair the first record's two checksums (and sometimes its length) so
        // the protobuf decoder and the conversion see the damage.
        if rng.one_in(16) || input.len() < 16 {
            return;
        }
        if rng.one_in(2) {
            let len = (input.len() - 16) as u64;
            input[..8].copy_from_slice(&len.to_le_bytes());
        }
        let len = u64::from_le_bytes(input[..8].try_into().unwrap_or_default());
        let crc = masked_crc(&input[..8]);
        input[8..12].copy_from_slice(&crc.to_le_bytes());
        if let Some(end) = usize::try_from(len).ok().and_then(|l| l.checked_add(12)) {
            if end + 4 <= input.len() {
                let crc = masked_crc(&input[12..end]);
                input[end..end + 4].copy_from_slice(&crc.to_le_bytes());
            }
        }
    }
    fn run(&self, input: &[u8]) -> Outcome {
        let mut last = String::from("Ok, no record");
        for (i, record) in Records::new(input).enumerate() {
            let record = match record {
                Ok(r) => r,
                Err(_) => return "framing".into(),
            };
            let world = match decode_scenario(&record, &format!("record {i}")) {
                Ok(w) => w,
                Err(e) => {
                    let text = format!("{e:#}");
                    return if text.contains("protobuf") {
                        "protobuf".into()
                    } else {
                        "conversion".into()
                    };
                }
            };
            let samples = eomap_tools::data::import::womd::present_steps(&world)
                .step_by(10)
                .filter_map(|t| eomap_tools::data::sample::make_sample(&world, t))
                .count();
            last = format!("Ok, {} samples", if samples > 0 { "some" } else { "no" });
        }
        last
    }
}
