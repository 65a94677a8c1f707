//! Dataset shards: safetensors files readable from PyTorch with `safetensors`.
//!
//! | tensor | dtype | shape | content |
//! | --- | --- | --- | --- |
//! | `input` | I8 | `[N, 8, 64, 64]` | the kernel's raster |
//! | `eom` | U8 | `[N, 64, 64]` | ground-truth earliest occupancy, steps 0..=30 |
//! | `unseen` | U8 | `[N, 64, 64]` | unseen-vehicle mask, 0/1 |
//! | `agents` | F32 | `[N, 64, 16]` | seen agents for the physics baselines (below) |
//!
//! `agents` rows: `valid, class (0 vehicle, 1 pedestrian, 2 cyclist), length,
//! width`, then for 0 s, -0.5 s, -1.0 s each `observed, x, y, heading` in the
//! ego frame. Metadata: `format` = `eomap-shard-1`, `source`, `seed`, and
//! `samples`, a JSON list of `scene@present_step` ids. Recorded samples also
//! carry `origins`, a JSON list beside `samples` of
//! `{dataset, format, scenario, ego, ego_rule, t0, interpolated,
//! resampled_from_s}` (`null` for a simulated sample), so that every sample
//! names its source, scenario, ego and present frame (`t0`, the step index
//! in the scenario at 10 Hz).
//!
//! A data directory holds `*.safetensors` shards, read in name order.

use crate::data::sample::{AgentKinematics, Sample};
use crate::data::world::{Class, Origin};
use anyhow::{bail, Context, Result};
use eomap::channel;
use eomap::geometry::{CELLS, GRID};
use eomap::scene::{Pose, MAX_AGENTS};
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Most samples a shard holds (`simulate --shard-size` is bounded by it).
pub const MAX_SHARD_SAMPLES: usize = 16_384;
/// Largest shard file read: [`MAX_SHARD_SAMPLES`] samples of 45,056 bytes
/// each (raster, truth, unseen mask, agents) and the metadata; a larger
/// file is no shard and is refused before it is read.
pub const MAX_SHARD_BYTES: u64 = (MAX_SHARD_SAMPLES as u64) * 45_056 + (MAX_SHARD_SAMPLES as u64) * 64 + (1 << 20);

/// Format tag in every shard's metadata.
pub const FORMAT: &str = "eomap-shard-1";
/// Floats per agent row.
pub const AGENT_FIELDS: usize = 16;
/// Largest magnitude of an `agents` value: positions (m), speeds (m/s),
/// headings and sizes of agents near a 50 m region are all far below it.
pub const MAX_AGENT_MAGNITUDE: f32 = 1e4;
/// Raster values per sample.
pub const INPUT_LEN: usize = channel::COUNT * CELLS;

/// Samples in memory, column-wise as in the file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Shard {
    /// `[N, 8, 64, 64]`.
    pub input: Vec<i8>,
    /// `[N, 64, 64]`.
    pub eom: Vec<u8>,
    /// `[N, 64, 64]`.
    pub unseen: Vec<u8>,
    /// `[N, 64, 16]`.
    pub agents: Vec<f32>,
    /// `scene@present` per sample.
    pub ids: Vec<String>,
    /// Where the samples come from.
    pub source: String,
    /// The seed, when simulated.
    pub seed: Option<u64>,
    /// Per sample, where a recorded one came from; empty when no sample
    /// of the shard is recorded.
    pub origins: Vec<Option<SampleOrigin>>,
    /// Per sample, its simulated scene's vehicle arrival rate; empty when
    /// no sample of the shard has one (recorded data, older shards).
    pub vehicle_arrival_rates: Vec<Option<f32>>,
}

/// A recorded sample's provenance: its scene's [`Origin`] and its present frame.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SampleOrigin {
    /// Dataset, format, scenario and ego.
    #[serde(flatten)]
    pub origin: Origin,
    /// The present frame: the step index in the scenario at 10 Hz.
    pub t0: usize,
}

fn encode_agents(agents: &[AgentKinematics]) -> Vec<f32> {
    let mut rows = vec![0f32; MAX_AGENTS * AGENT_FIELDS];
    for (row, a) in rows.chunks_exact_mut(AGENT_FIELDS).zip(agents.iter().take(MAX_AGENTS)) {
        row[0] = 1.0;
        row[1] = match a.class {
            Class::Vehicle => 0.0,
            Class::Pedestrian => 1.0,
            Class::Cyclist => 2.0,
        };
        row[2] = a.size[0];
        row[3] = a.size[1];
        for (j, pose) in a.poses.iter().enumerate() {
            if let Some(p) = pose {
                row[4 + 4 * j..8 + 4 * j].copy_from_slice(&[1.0, p.x, p.y, p.heading]);
            }
        }
    }
    rows
}

/// The seen agents of one sample, decoded from its rows.
pub fn decode_agents(rows: &[f32]) -> Vec<AgentKinematics> {
    rows.chunks_exact(AGENT_FIELDS)
        .filter(|r| r[0] == 1.0)
        .map(|r| AgentKinematics {
            size: [r[2], r[3]],
            class: match r[1] as u8 {
                1 => Class::Pedestrian,
                2 => Class::Cyclist,
                _ => Class::Vehicle,
            },
            poses: [0, 1, 2]
                .map(|j| (r[4 + 4 * j] == 1.0).then(|| Pose::new(r[5 + 4 * j], r[6 + 4 * j], r[7 + 4 * j]))),
        })
        .collect()
}

impl Shard {
    /// Samples held.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// Holds no sample.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Columns from samples.
    pub fn from_samples(samples: &[Sample], source: &str, seed: Option<u64>) -> Self {
        let mut s = Shard {
            source: source.to_string(),
            seed,
            ..Shard::default()
        };
        for sample in samples {
            s.input.extend_from_slice(sample.input.as_slice());
            s.eom.extend_from_slice(&sample.eom);
            s.unseen.extend_from_slice(&sample.unseen);
            s.agents.extend(encode_agents(&sample.agents));
            s.ids.push(format!("{}@{}", sample.scene, sample.present));
            s.origins.push(sample.origin.clone().map(|origin| SampleOrigin {
                origin,
                t0: sample.present,
            }));
            s.vehicle_arrival_rates.push(sample.vehicle_arrival_rate);
        }
        if s.origins.iter().all(Option::is_none) {
            s.origins.clear();
        }
        if s.vehicle_arrival_rates.iter().all(Option::is_none) {
            s.vehicle_arrival_rates.clear();
        }
        s
    }

    /// Sample `i`'s raster.
    pub fn input(&self, i: usize) -> &[i8] {
        &self.input[i * INPUT_LEN..(i + 1) * INPUT_LEN]
    }

    /// Sample `i`'s ground truth.
    pub fn eom(&self, i: usize) -> &[u8] {
        &self.eom[i * CELLS..(i + 1) * CELLS]
    }

    /// Sample `i`'s unseen mask.
    pub fn unseen(&self, i: usize) -> &[u8] {
        &self.unseen[i * CELLS..(i + 1) * CELLS]
    }

    /// Sample `i`'s drivable mask, as its input raster shows it.
    pub fn drivable(&self, i: usize) -> Vec<bool> {
        self.input(i)[channel::DRIVABLE * CELLS..(channel::DRIVABLE + 1) * CELLS]
            .iter()
            .map(|&v| v > 0)
            .collect()
    }

    /// Sample `i`'s decided cells: those its raster does not already show
    /// occupied ([`eomap::Raster::known_occupied`]), where a map can be wrong.
    pub fn decided(&self, i: usize) -> Vec<bool> {
        match eomap::Raster::from_slice(self.input(i)) {
            Some(raster) => (0..CELLS).map(|c| !raster.known_occupied(c)).collect(),
            None => vec![false; CELLS],
        }
    }

    /// Sample `i`'s seen agents (their kinematics, for the physics baselines).
    pub fn agents(&self, i: usize) -> Vec<AgentKinematics> {
        decode_agents(&self.agents[i * MAX_AGENTS * AGENT_FIELDS..(i + 1) * MAX_AGENTS * AGENT_FIELDS])
    }

    /// Appends `other`'s samples after this shard's (its source and seed
    /// are the caller's to merge).
    fn append(&mut self, other: Shard) {
        self.input.extend(other.input);
        self.eom.extend(other.eom);
        self.unseen.extend(other.unseen);
        self.agents.extend(other.agents);
        let (n, m) = (self.ids.len(), other.ids.len());
        append_padded(&mut self.origins, other.origins, n, m);
        append_padded(&mut self.vehicle_arrival_rates, other.vehicle_arrival_rates, n, m);
        self.ids.extend(other.ids);
    }

    /// Samples `range` (clamped to the shard) as a shard of their own, of
    /// the same source and seed.
    pub fn slice(&self, range: std::ops::Range<usize>) -> Shard {
        let (start, end) = (range.start.min(self.len()), range.end.min(self.len()));
        let end = end.max(start);
        let agent_rows = MAX_AGENTS * AGENT_FIELDS;
        Shard {
            input: self.input[start * INPUT_LEN..end * INPUT_LEN].to_vec(),
            eom: self.eom[start * CELLS..end * CELLS].to_vec(),
            unseen: self.unseen[start * CELLS..end * CELLS].to_vec(),
            agents: self.agents[start * agent_rows..end * agent_rows].to_vec(),
            ids: self.ids[start..end].to_vec(),
            source: self.source.clone(),
            seed: self.seed,
            origins: self.origins.get(start..end).map(<[_]>::to_vec).unwrap_or_default(),
            vehicle_arrival_rates: self
                .vehicle_arrival_rates
                .get(start..end)
                .map(<[_]>::to_vec)
                .unwrap_or_default(),
        }
    }

    /// Sample `i`'s simulated vehicle arrival rate, when it has one.
    pub fn vehicle_arrival_rate(&self, i: usize) -> Option<f32> {
        self.vehicle_arrival_rates.get(i).copied().flatten()
    }

    /// Sample `i`'s provenance, when it is recorded.
    pub fn origin(&self, i: usize) -> Option<&SampleOrigin> {
        self.origins.get(i).and_then(Option::as_ref)
    }

    /// The safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let n = self.len();
        let agents: Vec<u8> = self.agents.iter().flat_map(|v| v.to_le_bytes()).collect();
        let input: Vec<u8> = self.input.iter().map(|&v| v as u8).collect();
        let tensors = vec![
            (
                "input",
                TensorView::new(Dtype::I8, vec![n, channel::COUNT, GRID, GRID], &input)?,
            ),
            ("eom", TensorView::new(Dtype::U8, vec![n, GRID, GRID], &self.eom)?),
            ("unseen", TensorView::new(Dtype::U8, vec![n, GRID, GRID], &self.unseen)?),
            (
                "agents",
                TensorView::new(Dtype::F32, vec![n, MAX_AGENTS, AGENT_FIELDS], &agents)?,
            ),
        ];
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("source".to_string(), self.source.clone());
        meta.insert("seed".to_string(), self.seed.map(|s| s.to_string()).unwrap_or_default());
        meta.insert("samples".to_string(), serde_json::to_string(&self.ids)?);
        if !self.origins.is_empty() {
            meta.insert("origins".to_string(), serde_json::to_string(&self.origins)?);
        }
        if !self.vehicle_arrival_rates.is_empty() {
            meta.insert(
                "vehicle_arrival_rates".to_string(),
                serde_json::to_string(&self.vehicle_arrival_rates)?,
            );
        }
        Ok(safetensors::serialize(tensors, Some(meta))?)
    }

    /// Writes the shard atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        crate::io::write_bytes(path, &self.to_bytes()?)
    }

    /// Reads and checks a shard; errors name the file and the tensor.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = crate::io::read_bounded(path, MAX_SHARD_BYTES, "shard")?;
        Self::from_bytes(&bytes).with_context(|| format!("{} is not an eomap shard", path.display()))
    }

    /// Parses and checks shard bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let (_, metadata) =
            SafeTensors::read_metadata(bytes).context("not a safetensors file (truncated or foreign)")?;
        let meta = metadata.metadata().clone().unwrap_or_default();
        if meta.get("format").map(String::as_str) != Some(FORMAT) {
            bail!("metadata `format` is not {FORMAT}");
        }
        let ids: Vec<String> =
            serde_json::from_str(meta.get("samples").map_or("", String::as_str)).context("metadata `samples`")?;
        let n = ids.len();
        let origins: Vec<Option<SampleOrigin>> = match meta.get("origins") {
            None => Vec::new(),
            Some(text) => serde_json::from_str(text).context("metadata `origins`")?,
        };
        if !origins.is_empty() && origins.len() != n {
            bail!("metadata `origins` names {} samples, `samples` {n}", origins.len());
        }
        let vehicle_arrival_rates: Vec<Option<f32>> = match meta.get("vehicle_arrival_rates") {
            None => Vec::new(),
            Some(text) => serde_json::from_str(text).context("metadata `vehicle_arrival_rates`")?,
        };
        if !vehicle_arrival_rates.is_empty() && vehicle_arrival_rates.len() != n {
            bail!(
                "metadata `vehicle_arrival_rates` names {} samples, `samples` {n}",
                vehicle_arrival_rates.len()
            );
        }
        if let Some(r) = vehicle_arrival_rates
            .iter()
            .flatten()
            .find(|r| !r.is_finite() || **r < 0.0)
        {
            bail!("metadata `vehicle_arrival_rates` holds {r}: a rate is finite and not negative");
        }
        let tensors = SafeTensors::deserialize(bytes).context("not a safetensors file")?;
        let get = |name: &str, dtype: Dtype, shape: Vec<usize>| -> Result<Vec<u8>> {
            let t = tensors
                .tensor(name)
                .with_context(|| format!("tensor `{name}` is missing"))?;
            if t.dtype() != dtype || t.shape() != shape.as_slice() {
                bail!(
                    "tensor `{name}` is {:?} {:?}, expected {:?} {:?}",
                    t.dtype(),
                    t.shape(),
                    dtype,
                    shape
                );
            }
            Ok(t.data().to_vec())
        };
        let input = get("input", Dtype::I8, vec![n, channel::COUNT, GRID, GRID])?;
        let eom = get("eom", Dtype::U8, vec![n, GRID, GRID])?;
        let unseen = get("unseen", Dtype::U8, vec![n, GRID, GRID])?;
        let agents = get("agents", Dtype::F32, vec![n, MAX_AGENTS, AGENT_FIELDS])?;
        if let Some(v) = eom.iter().find(|&&v| v as usize > eomap::geometry::T) {
            bail!("tensor `eom` holds {v}, past T");
        }
        if unseen.iter().any(|&v| v > 1) {
            bail!("tensor `unseen` is not 0/1");
        }
        let agents: Vec<f32> = agents
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        if let Some((at, v)) = agents
            .iter()
            .enumerate()
            .find(|(_, v)| !v.is_finite() || v.abs() > MAX_AGENT_MAGNITUDE)
        {
            bail!(
                "tensor `agents` holds {v} at element {at}; values must be finite and within ±{MAX_AGENT_MAGNITUDE:e}"
            );
        }
        Ok(Shard {
            input: input.into_iter().map(|v| v as i8).collect(),
            eom,
            unseen,
            agents,
            ids,
            source: meta.get("source").cloned().unwrap_or_default(),
            seed: meta.get("seed").and_then(|s| s.parse().ok()),
            origins,
            vehicle_arrival_rates,
        })
    }
}

/// `theirs` (of `m` samples) after `ours` (of `n`), each padded with `None`
/// to its samples, unless neither holds anything.
fn append_padded<T: Clone>(ours: &mut Vec<Option<T>>, mut theirs: Vec<Option<T>>, n: usize, m: usize) {
    if ours.is_empty() && theirs.is_empty() {
        return;
    }
    ours.resize(n, None);
    theirs.resize(m, None);
    ours.extend(theirs);
}

/// The shard files of a data directory, in name order (a file is taken as one shard).
pub fn shard_paths(dir: &Path) -> Result<Vec<PathBuf>> {
    if dir.is_file() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read data directory {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        bail!("no .safetensors shards in {}", dir.display());
    }
    Ok(paths)
}

/// All samples of a data directory as one shard.
pub fn read_dir(dir: &Path) -> Result<Shard> {
    let mut all = Shard::default();
    for path in shard_paths(dir)? {
        let s = Shard::read(&path)?;
        if all.source.is_empty() {
            all.source.clone_from(&s.source);
            all.seed = s.seed;
        }
        all.append(s);
    }
    Ok(all)
}

/// The samples of a data directory in chunks of at most `size`, shard
/// file by shard file, in [`read_dir`]'s order: a reader holds one shard
/// file and one chunk at a time, whatever the set's size.
pub fn chunks(dir: &Path, size: usize) -> Result<impl Iterator<Item = Result<Shard>>> {
    let size = size.max(1);
    let paths = shard_paths(dir)?;
    Ok(paths.into_iter().flat_map(move |path| {
        let read: Vec<Result<Shard>> = match Shard::read(&path) {
            Err(e) => vec![Err(e)],
            Ok(s) => (0..s.len())
                .step_by(size)
                .map(|at| Ok(s.slice(at..at + size)))
                .collect(),
        };
        read
    }))
}

/// All samples of several data directories as one shard, in the order
/// given; its source names every directory's source, ` + ` between them.
pub fn read_dirs(dirs: &[PathBuf]) -> Result<Shard> {
    let mut all = Shard::default();
    for dir in dirs {
        let s = read_dir(dir)?;
        if all.source.is_empty() {
            all.seed = s.seed;
        } else if all.seed != s.seed {
            all.seed = None;
        }
        if !all.source.split(" + ").any(|known| known == s.source) {
            all.source = if all.source.is_empty() {
                s.source.clone()
            } else {
                format!("{} + {}", all.source, s.source)
            };
        }
        all.append(s);
    }
    Ok(all)
}

/// Index batches `0..n` of `size` (the last may be shorter): the one batch
/// loop of the tools that run the float model over a data set.
pub fn batches(n: usize, size: usize) -> impl Iterator<Item = Vec<usize>> {
    let size = size.max(1);
    (0..n)
        .step_by(size)
        .map(move |start| (start..(start + size).min(n)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> Shard {
        Shard {
            input: (0..2 * INPUT_LEN).map(|i| (i % 251) as i8).collect(),
            eom: (0..2 * CELLS).map(|i| (i % 31) as u8).collect(),
            unseen: (0..2 * CELLS).map(|i| (i % 2) as u8).collect(),
            agents: (0..2 * MAX_AGENTS * AGENT_FIELDS).map(|i| i as f32).collect(),
            ids: vec!["a@20".into(), "a@30".into()],
            source: "test".into(),
            seed: Some(3),
            // One recorded sample beside a simulated one: both round-trip.
            origins: vec![
                Some(SampleOrigin {
                    origin: Origin {
                        dataset: "womd".into(),
                        format: "womd-json".into(),
                        scenario: "a".into(),
                        ego: "17".into(),
                        ego_rule: "recorded".into(),
                        interpolated: false,
                        resampled_from_s: Some(0.04),
                    },
                    t0: 20,
                }),
                None,
            ],
            // The simulated one's arrival rate round-trips too.
            vehicle_arrival_rates: vec![None, Some(0.35)],
        }
    }

    #[test]
    fn round_trip() {
        let s = tiny();
        assert_eq!(Shard::from_bytes(&s.to_bytes().unwrap()).unwrap(), s);
    }

    #[test]
    fn damaged_or_foreign_files_are_refused() {
        let bytes = tiny().to_bytes().unwrap();
        for cut in [0, 7, 100, bytes.len() / 2, bytes.len() - 1] {
            assert!(Shard::from_bytes(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        let data = [0u8; 4];
        let foreign =
            safetensors::serialize(vec![("x", TensorView::new(Dtype::U8, vec![4], &data).unwrap())], None).unwrap();
        let err = format!("{:#}", Shard::from_bytes(&foreign).unwrap_err());
        assert!(err.contains("format"), "{err}");
        let dir = tempfile::tempdir().unwrap();
        assert!(format!("{:#}", read_dir(dir.path()).unwrap_err()).contains("no .safetensors"));
    }

    #[test]
    fn several_directories_read_as_one_set_in_the_order_given() {
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let first = tiny();
        let mut second = tiny();
        second.ids = vec!["b@20".into(), "b@30".into()];
        second.source = "other".into();
        second.seed = Some(11);
        second.origins.clear(); // a simulated set after a recorded one
        first.write(&a.path().join("shard-00000.safetensors")).unwrap();
        second.write(&b.path().join("shard-00000.safetensors")).unwrap();
        let dirs = [a.path().to_path_buf(), b.path().to_path_buf()];
        let all = read_dirs(&dirs).unwrap();
        assert_eq!(all.ids, ["a@20", "a@30", "b@20", "b@30"]);
        assert_eq!(all.input[..first.input.len()], first.input[..]);
        assert_eq!(all.eom[first.eom.len()..], second.eom[..]);
        assert_eq!((all.source.as_str(), all.seed), ("test + other", None));
        assert_eq!(all.origins, [first.origins[0].clone(), None, None, None]);
        assert_eq!(all.origin(0).map(|o| o.t0), Some(20));
        // One directory is read_dir's set; the same one twice names its source once.
        assert_eq!(read_dirs(&dirs[..1]).unwrap(), read_dir(a.path()).unwrap());
        assert_eq!(read_dirs(&[dirs[0].clone(), dirs[0].clone()]).unwrap().source, "test");
        let missing = a.path().join("missing");
        assert!(read_dirs(&[dirs[0].clone(), missing]).is_err());
    }

    #[test]
    fn batches_cover_every_index_once_in_order() {
        let all: Vec<Vec<usize>> = batches(7, 3).collect();
        assert_eq!(all, vec![vec![0, 1, 2], vec![3, 4, 5], vec![6]]);
        assert_eq!(batches(0, 3).count(), 0);
    }
}
