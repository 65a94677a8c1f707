//! The methods that make maps: the physics baselines and the int8 kernel
//! here, the float model in [`crate::float`]. Each is a [`Method`], so
//! [`super::evaluate`] runs any mix of them over a data set.

use crate::data::shard::Shard;
use crate::eval::baselines::{self, Baseline};
use anyhow::{Context, Result};
use eomap::ops::floor::Floor;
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

pub use crate::signing::MAX_BLOB_BYTES;

/// The bytes of a blob file, refused before reading if larger than any blob.
pub fn read_blob(path: &Path) -> Result<Vec<u8>> {
    crate::io::read_bounded(path, MAX_BLOB_BYTES, "blob")
}

/// The blob tools use when none is named: `weights/eomap-int8.bin` as it is
/// on disk now (what `eval` and `demo` read), or without the file the copy
/// compiled into this binary (`eomap::BUNDLED_BLOB`). Not the compiled copy
/// first: a binary built before the file last changed holds the old blob.
pub fn default_blob() -> Result<(Vec<u8>, String)> {
    let path = weights_dir().join("eomap-int8.bin");
    if path.exists() {
        return Ok((read_blob(&path)?, path.display().to_string()));
    }
    Ok((
        eomap::BUNDLED_BLOB.to_vec(),
        "the blob compiled into this binary (eomap::BUNDLED_BLOB)".to_string(),
    ))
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

    /// Which head the blob holds.
    pub fn head(&self) -> eomap::arch::HeadKind {
        self.model.weights().head()
    }

    /// The trade-off `λ` a distributional blob holds, as a real number.
    pub fn tradeoff(&self) -> Option<f64> {
        let one = eomap::ops::cdf_head::MAX_TRADEOFF as f64;
        self.model.weights().tradeoff().map(|q| q as f64 / one)
    }

    /// The physics floor the blob holds ([`eomap::Weights::floor`]).
    pub fn floor(&self) -> Option<Floor> {
        self.model.weights().floor()
    }

    /// The same blob with the physics floor `floor` (`None`: none), as
    /// firmware would set it ([`eomap::Weights::with_floor`]).
    pub fn with_floor(&self, floor: Option<Floor>) -> Result<Self> {
        let weights = self
            .model
            .weights()
            .with_floor(floor)
            .map_err(|e| anyhow::anyhow!("floor {floor:?}: {e}"))?;
        Ok(Self {
            model: eomap::Model::new(weights),
        })
    }

    /// The trade-off `λ` a distributional blob holds, `Q24`.
    pub fn model_tradeoff(&self) -> Option<i32> {
        self.model.weights().tradeoff()
    }

    /// The blob's tie margin ([`eomap::Weights::tie_margin`]).
    pub fn tie_margin(&self) -> Option<eomap::ops::cdf_head::TieMargin> {
        self.model.weights().tie_margin()
    }

    /// The same blob at tie margin `margin`, as firmware would set it.
    pub fn with_tie_margin(&self, margin: eomap::ops::cdf_head::TieMargin) -> Result<Self> {
        let weights = self
            .model
            .weights()
            .with_tie_margin(margin)
            .map_err(|e| anyhow::anyhow!("tie margin {margin:?}: {e}"))?;
        Ok(Self {
            model: eomap::Model::new(weights),
        })
    }

    /// A distributional blob's maps of every sample of `data` at each
    /// trade-off of `lambdas`, exactly as the kernel makes them at that `λ`
    /// ([`eomap::Weights::with_tradeoff`]), at the blob's own tie margin.
    pub fn tradeoff_maps(&self, data: &Shard, lambdas: &[f64]) -> Result<Vec<(f64, Vec<Vec<u8>>)>> {
        let tie_margin = self.tie_margin().unwrap_or_default();
        let decisions: Vec<eomap::Decision> = lambdas
            .iter()
            .map(|&l| {
                let tradeoff = eomap::ops::cdf_head::tradeoff_q24(l)
                    .with_context(|| format!("trade-off {l} is outside (0, 1]"))?;
                Ok(eomap::Decision { tradeoff, tie_margin })
            })
            .collect::<Result<_>>()?;
        let maps = self.decision_maps(data, data.len(), &decisions)?;
        Ok(lambdas.iter().copied().zip(maps).collect())
    }

    /// A distributional blob's maps of the first `n` samples of `data` at
    /// each of `decisions` (`[decision][sample]`), exactly as the kernel
    /// makes them there: the network runs once per sample, the head's
    /// distributions once ([`eomap::Model::head_distributions`]), and each
    /// decision on them ([`eomap::Model::map_from_distributions`], the
    /// head's own step, tested against it).
    pub fn decision_maps(&self, data: &Shard, n: usize, decisions: &[eomap::Decision]) -> Result<Vec<Vec<Vec<u8>>>> {
        if self.head() != eomap::arch::HeadKind::Distribution {
            anyhow::bail!("the blob has a map head: it has no trade-off to move");
        }
        let per_sample: Vec<Vec<Vec<u8>>> = (0..n.min(data.len()))
            .into_par_iter()
            .map(|i| {
                let raster = eomap::Raster::from_slice(data.input(i)).context("raster size")?;
                WORKSPACE.with_borrow_mut(|ws| {
                    let mut eom = eomap::Eom::free();
                    self.model
                        .predict(&raster, ws, &mut eom)
                        .map_err(|e| anyhow::anyhow!("inference: {e}"))?;
                    let mut distributions = vec![[0i32; eomap::ops::cdf_head::BINS]; eomap::geometry::CELLS];
                    self.model
                        .head_distributions(&raster, ws, &mut distributions)
                        .map_err(|e| anyhow::anyhow!("head: {e}"))?;
                    decisions
                        .iter()
                        .map(|&at| {
                            self.model
                                .map_from_distributions(&raster, &distributions, at, &mut eom)
                                .map_err(|e| anyhow::anyhow!("head: {e}"))?;
                            Ok(eom.bits().collect())
                        })
                        .collect()
                })
            })
            .collect::<Result<_>>()?;
        Ok((0..decisions.len())
            .map(|k| per_sample.iter().map(|maps| maps[k].clone()).collect())
            .collect())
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
