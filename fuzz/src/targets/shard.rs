//! Shard parsing.

use crate::{Outcome, Rng, Target};
use eomap_tools::data::shard::Shard;

/// `Shard::from_bytes` on mutated shards.
pub struct ShardTarget {
    seeds: Vec<Vec<u8>>,
}

impl ShardTarget {
    /// Seeds: a small simulated shard (three samples).
    pub fn new() -> Self {
        let scenes = eomap_tools::data::sim::simulate_scene(5, 0);
        let samples: Vec<_> = eomap_tools::data::sim::sample_times(&scenes)
            .into_iter()
            .filter_map(|t| eomap_tools::data::sample::make_sample(&scenes, t))
            .take(3)
            .collect();
        let shard = Shard::from_samples(&samples, "fuzz seed", Some(5));
        Self {
            seeds: shard.to_bytes().into_iter().collect(),
        }
    }
}

impl Default for ShardTarget {
    fn default() -> Self {
        Self::new()
    }
}

impl Target for ShardTarget {
    fn name(&self) -> &'static str {
        "shard"
    }
    fn seeds(&self) -> &[Vec<u8>] {
        &self.seeds
    }
    fn hot(&self, input: &[u8]) -> Vec<std::ops::Range<usize>> {
        // The JSON header (its length is the first 8 bytes) and the agents at the end.
        let header = u64::from_le_bytes(input.get(..8).and_then(|b| b.try_into().ok()).unwrap_or_default());
        let header_end = (8 + header.min(1 << 20) as usize).min(input.len());
        vec![0..header_end, input.len().saturating_sub(4096)..input.len()]
    }
    fn fix_up(&self, _input: &mut Vec<u8>, _rng: &mut Rng) {}
    fn run(&self, input: &[u8]) -> Outcome {
        match Shard::from_bytes(input) {
            Ok(s) => format!("Ok, {} samples", s.len().min(3)),
            Err(e) => {
                let text = format!("{e:#}");
                [
                    "metadata",
                    "missing",
                    "expected",
                    "past T",
                    "0/1",
                    "agents",
                    "safetensors",
                ]
                .iter()
                .find(|k| text.contains(*k))
                .map_or("other".into(), |k| format!("refused: {k}"))
            }
        }
    }
}
