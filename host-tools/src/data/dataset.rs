//! Writing data sets: samples made from scenes in parallel, a batch of
//! scenes at a time and in order, streamed shard by shard into a directory
//! that appears whole at the end.

use crate::data::sample::Sample;
use crate::data::shard::Shard;
use crate::data::world::{self, WorldScene};
use crate::io::{output_dir, PendingFile};
use anyhow::{bail, Context, Result};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Scenes processed together: enough for both cores, few enough that memory
/// stays flat (a sample is 45 KB; a simulated scene makes about 50).
const SCENES_PER_BATCH: usize = 64;

/// Running figures of a data command, for its closing line.
#[derive(Default)]
pub struct DataTally {
    /// Samples made.
    pub samples: usize,
    /// Samples with at least one unseen vehicle cell.
    pub with_unseen: usize,
    /// Fewest and most agents drawn in one sample.
    pub drawn: Option<(usize, usize)>,
    /// Cells of the unseen mask, and how many of them the raster calls drivable.
    pub unseen_cells: (usize, usize),
    /// Cells of vehicles at the present frame, and how many of them are drivable.
    pub vehicle_cells: (usize, usize),
}

impl DataTally {
    fn add(&mut self, sample: &Sample) {
        self.samples += 1;
        self.with_unseen += usize::from(sample.unseen.iter().any(|&u| u != 0));
        let (lo, hi) = self.drawn.unwrap_or((usize::MAX, 0));
        self.drawn = Some((lo.min(sample.drawn_agents), hi.max(sample.drawn_agents)));
        let drivable = sample.input.plane(eomap::channel::DRIVABLE);
        let vehicles = sample.input.plane(eomap::channel::VEHICLES);
        for ((&d, &u), &v) in drivable.iter().zip(&sample.unseen).zip(vehicles) {
            if u != 0 {
                self.unseen_cells.0 += 1;
                self.unseen_cells.1 += usize::from(d > 0);
            }
            if v == 127 {
                self.vehicle_cells.0 += 1;
                self.vehicle_cells.1 += usize::from(d > 0);
            }
        }
    }

    /// Shares (%) of the unseen mask's cells and of the present vehicles'
    /// cells that the raster calls drivable: a drivable area that misses
    /// where vehicles drive shows here (a map of lanes only, a parking lot).
    pub fn on_drivable(&self) -> (f64, f64) {
        let share = |(n, on): (usize, usize)| 100.0 * on as f64 / n.max(1) as f64;
        (share(self.unseen_cells), share(self.vehicle_cells))
    }

    /// Share of samples with unseen vehicles, %.
    pub fn unseen_share(&self) -> f64 {
        100.0 * self.with_unseen as f64 / self.samples.max(1) as f64
    }
}

/// Streams the samples of `scenes` (made in parallel, `SCENES_PER_BATCH` at a
/// time, kept in order) into `data`, and each scene into `scenes_out` if
/// given. `samples_of` turns a scene into its samples.
pub fn stream_samples(
    scenes: impl Iterator<Item = Result<WorldScene>>,
    samples_of: impl Fn(&WorldScene) -> Vec<Sample> + Sync,
    data: &mut PendingDataset,
    mut scenes_out: Option<&mut PendingFile>,
    progress: &indicatif::ProgressBar,
) -> Result<(usize, DataTally)> {
    let mut tally = DataTally::default();
    let mut count = 0;
    let mut scenes = scenes.peekable();
    while scenes.peek().is_some() {
        let batch: Vec<WorldScene> = scenes.by_ref().take(SCENES_PER_BATCH).collect::<Result<_>>()?;
        let made: Vec<Vec<Sample>> = batch.par_iter().map(&samples_of).collect();
        for (world, samples) in batch.iter().zip(made) {
            if let Some(out) = scenes_out.as_deref_mut() {
                out.fill(|w| world::write_scene(w, world))?;
            }
            for sample in samples {
                tally.add(&sample);
                data.push(sample)?;
            }
        }
        count += batch.len();
        progress.inc(batch.len() as u64);
    }
    progress.finish_and_clear();
    Ok((count, tally))
}

/// A data set directory, written shard by shard as samples come (so memory
/// stays flat in the number of samples) into a temporary directory beside
/// `out`, which replaces `out` at [`persist`](Self::persist). An existing
/// `out` is replaced only if it holds nothing but shards, so no other file
/// is ever lost; that is checked before any work.
pub struct PendingDataset {
    out: PathBuf,
    tmp: tempfile::TempDir,
    shard_size: usize,
    source: String,
    seed: Option<u64>,
    pending: Vec<crate::data::sample::Sample>,
    shards: usize,
    samples: usize,
    // After `tmp`, so the temporary directory is gone before its parents are removed.
    created: crate::io::CreatedDirs,
}

impl PendingDataset {
    /// Checks `out` and opens the temporary directory. Shards hold
    /// `shard_size` samples (at least 1).
    pub fn create(out: &Path, shard_size: usize, source: &str, seed: Option<u64>) -> Result<Self> {
        let (parent, created) = output_dir(out)?;
        if out.exists() {
            let foreign = std::fs::read_dir(out)
                .with_context(|| format!("{} exists and is not a directory", out.display()))?
                .filter_map(|e| e.ok())
                .find(|e| e.path().extension().is_none_or(|x| x != "safetensors"));
            if let Some(f) = foreign {
                bail!(
                    "refusing to replace {}: it holds {}, not only shards",
                    out.display(),
                    f.path().display()
                );
            }
        }
        let tmp = tempfile::Builder::new()
            .prefix(".eomap-data-")
            .tempdir_in(&parent)
            .with_context(|| {
                format!(
                    "cannot write {}: {} takes no new directory",
                    out.display(),
                    parent.display()
                )
            })?;
        Ok(Self {
            out: out.to_path_buf(),
            tmp,
            created,
            shard_size: shard_size.max(1),
            source: source.to_string(),
            seed,
            pending: Vec::new(),
            shards: 0,
            samples: 0,
        })
    }

    /// Adds a sample; a full shard is written at once.
    pub fn push(&mut self, sample: crate::data::sample::Sample) -> Result<()> {
        self.pending.push(sample);
        self.samples += 1;
        if self.pending.len() >= self.shard_size {
            self.flush()?;
        }
        Ok(())
    }

    /// Samples pushed so far.
    pub fn samples(&self) -> usize {
        self.samples
    }

    /// Writes the pending samples as the next shard.
    fn flush(&mut self) -> Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let shard = Shard::from_samples(&self.pending, &self.source, self.seed);
        shard.write(&self.tmp.path().join(format!("shard-{:05}.safetensors", self.shards)))?;
        self.shards += 1;
        self.pending.clear();
        Ok(())
    }

    /// Writes the last shard and moves the directory into place. A data set
    /// of no sample is an error, and nothing is written.
    pub fn persist(mut self) -> Result<()> {
        if self.samples == 0 {
            bail!("no sample to write to {}", self.out.display());
        }
        self.flush()?;
        if self.out.exists() {
            std::fs::remove_dir_all(&self.out).with_context(|| format!("cannot replace {}", self.out.display()))?;
        }
        let tmp = self.tmp.keep();
        std::fs::rename(&tmp, &self.out)
            .with_context(|| format!("cannot move the data set into {}", self.out.display()))?;
        self.created.keep();
        Ok(())
    }
}
