//! The methods that make maps: the physics baselines and the int8 kernel
//! here, the float model in [`crate::float`]. Each is a [`Method`], so
//! [`super::evaluate`] runs any mix of them over a data set.

use crate::data::shard::Shard;
use crate::eval::baselines::{self, Baseline};
use anyhow::{Context, Result};
use rayon::prelude::*;
use std::path::Path;

/// A predictor `eval` can run on every sample.
pub trait Method: Sync {
    /// Name in tables, JSON and dumps.
    fn name(&self) -> &str;
    /// The EOM (U5F3 bits) for sample `i`.
    fn predict(&self, data: &Shard, i: usize) -> Result<Vec<u8>>;
}

/// A physics baseline as a [`Method`].
pub struct BaselineMethod(pub Baseline);

impl Method for BaselineMethod {
    fn name(&self) -> &str {
        baselines::name(self.0)
    }
    fn predict(&self, data: &Shard, i: usize) -> Result<Vec<u8>> {
        Ok(baselines::predict(self.0, &data.agents(i), &data.drivable(i)))
    }
}

/// Largest blob file read: a blob for this architecture is 131 KiB and must
/// fit the Cortex-M7's flash; a file past this bound is refused unread.
pub const MAX_BLOB_BYTES: u64 = 1 << 20;

/// The bytes of a blob file, refused before reading if larger than any blob.
pub fn read_blob(path: &Path) -> Result<Vec<u8>> {
    crate::io::read_bounded(path, MAX_BLOB_BYTES, "blob")
}

/// The blob tools use when none is named: the bundled one.
pub fn default_blob() -> (Vec<u8>, String) {
    (
        eomap::BUNDLED_BLOB.to_vec(),
        "the bundled blob (weights/eomap-int8.bin)".to_string(),
    )
}

/// The int8 kernel (the no_std crate itself) on host data: the one int8
/// runner of `eval`, `check`, `quantize` and the firmware comparison. The
/// blob is parsed and checked once; each thread keeps one workspace.
#[derive(Clone, Copy)]
pub struct Int8<'a> {
    model: eomap::Model<'a>,
}

impl<'a> Int8<'a> {
    /// Checks a blob and borrows it.
    pub fn parse(blob: &'a [u8]) -> Result<Self> {
        let weights = eomap::Weights::parse(blob).map_err(|e| anyhow::anyhow!("blob: {e}"))?;
        Ok(Self {
            model: eomap::Model::new(weights),
        })
    }

    /// The kernel's map (U5F3 bits) of one raster (channel-major int8 values).
    pub fn predict(&self, raster: &[i8]) -> Result<Vec<u8>> {
        let raster = eomap::Raster::from_slice(raster).context("raster size")?;
        let mut eom = eomap::Eom::free();
        WORKSPACE
            .with_borrow_mut(|ws| self.model.predict(&raster, ws, &mut eom))
            .map_err(|e| anyhow::anyhow!("inference: {e}"))?;
        Ok(eom.bits().collect())
    }

    /// The maps of the first `n` samples of `data`, in parallel.
    pub fn predict_all(&self, data: &Shard, n: usize) -> Result<Vec<Vec<u8>>> {
        (0..n.min(data.len()))
            .into_par_iter()
            .map(|i| self.predict(data.input(i)))
            .collect()
    }
}

thread_local! {
    /// One kernel workspace per thread, reused for every sample.
    static WORKSPACE: std::cell::RefCell<Box<eomap::Workspace>> = std::cell::RefCell::new(Box::default());
}

impl Method for Int8<'_> {
    fn name(&self) -> &str {
        "int8"
    }
    fn predict(&self, data: &Shard, i: usize) -> Result<Vec<u8>> {
        Int8::predict(self, data.input(i))
    }
}

/// Where the shipped weights live.
pub fn weights_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights")
}
