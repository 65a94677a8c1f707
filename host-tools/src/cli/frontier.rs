//! `eomap frontier`: every method's MR–aggressiveness trade-off, operating
//! points chosen on a calibration set and read on a validation set.

use crate::data::shard;
use crate::eval::frontier::{self, Base, Knob};
use crate::eval::inflow;
use crate::eval::methods::{read_blob, Int8};
use crate::float::model::{FloatModel, HeadKind};
use crate::io::{persist_all, PendingFile};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;

/// Head-bias shifts tried for the float model, logits (positive: earlier).
pub const FLOAT_SHIFTS: [f64; 29] = [
    -6.0, -5.0, -4.0, -3.5, -3.0, -2.5, -2.0, -1.75, -1.5, -1.25, -1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0,
    1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 2.75, 3.0, 3.5, 4.0,
];

/// Trade-offs tried for a distributional model: 48 from 1e-4 to 0.1, evenly
/// spaced in log (the curve runs from the map saying "soon" almost everywhere
/// to the free map over that range), one inside each of the steps where
/// the near-certain cells let go, and the model's own.
///
/// A cell sure to be occupied at step `k` costs `λ (C - k)` of aggressiveness
/// against one miss, so at `λ = 1 / (C - k)` all such cells turn free at
/// once. The near-certain cells are the seen vehicles' next steps, so the
/// curve falls in steps between 1/31 and 1/16, and the log-spaced trade-offs
/// alone step over the steepest (the shipped model: aggressiveness 3.29 to
/// 2.36 between two neighbours, on 60 scenes of seed 2). A trade-off
/// between each pair of thresholds, `1 / (C - k - 1/2)` for `k` = 0..15,
/// reads every step.
pub fn cdf_tradeoffs(own: f64) -> Vec<f64> {
    let mut out = tradeoff_grid();
    out.push(own);
    out.sort_by(f64::total_cmp);
    out.dedup();
    out
}

/// [`cdf_tradeoffs`] without a model's own: what the seen-future oracle is moved along by.
pub fn tradeoff_grid() -> Vec<f64> {
    let (lo, hi, n) = (1e-4f64, 0.1f64, 48);
    let log_spaced = (0..n).map(|i| lo * (hi / lo).powf(i as f64 / (n - 1) as f64));
    let c = eomap::geometry::T as f64 + 1.0;
    let between_thresholds = (0..16).map(|k| 1.0 / (c - k as f64 - 0.5));
    let mut out: Vec<f64> = log_spaced.chain(between_thresholds).collect();
    out.sort_by(f64::total_cmp);
    out.dedup();
    out
}

/// Each method's MR–aggressiveness frontier: tables (the operating points
/// chosen on calibration, and each method's best case on validation),
/// `frontier.json`, `frontier.png` and `frontier.svg` in OUT.
#[derive(Args, Clone, Debug)]
pub struct FrontierArgs {
    /// Validation data: where operating points are read (never chosen).
    #[arg(long)]
    pub data: PathBuf,
    /// Calibration data: where operating points are chosen.
    #[arg(long)]
    pub calib: PathBuf,
    /// Float weights to put on the frontier.
    #[arg(long)]
    pub float: Option<PathBuf>,
    /// int8 blob to put on the frontier.
    #[arg(long)]
    pub int8: Option<PathBuf>,
    /// Folder for frontier.json, frontier.png and frontier.svg.
    #[arg(long)]
    pub out: PathBuf,
    /// Also put the distributional models on the frontier with the physics
    /// floor (`float+cm`, `int8+cm`: the map never later than the prior's
    /// step moved 0-4 steps earlier, `ops::floor`), the floor chosen with the
    /// trade-off per budget on the calibration set. The kernel sets it with
    /// `Weights::with_floor`; `quantize --floor` writes it into a blob.
    #[arg(long)]
    pub floor: bool,
    /// Also put the seen-future oracle on the frontier (`oracle`, not a
    /// method: it is told the truth wherever no unseen vehicle goes, and
    /// the unseen vehicles' arrival rate by distance to the region's edge,
    /// counted on the calibration set; `eval::oracle`): how far better
    /// prediction of the seen vehicles alone could go. When both sets are
    /// simulated, also `oracle+rate`: the same told each scene's true
    /// vehicle arrival rate, which no map of the region sees.
    #[arg(long)]
    pub oracle: bool,
}

/// Samples per chunk: `frontier` holds one chunk's maps at a time, and
/// each knob's sums ([`frontier::Sums`]), whatever the sets' sizes.
pub const CHUNK_SAMPLES: usize = 256;

/// The methods a frontier reads, ready to make their maps chunk by chunk.
struct Methods<'a> {
    float: Option<FloatModel>,
    int8: Option<Int8<'a>>,
    /// The int8 blob without its own floor, for `int8+cm` (`None`: the blob has none).
    int8_unfloored: Option<Int8<'a>>,
    floor: bool,
    oracle: Option<frontier::OracleDecisions>,
}

impl Methods<'_> {
    /// Every method's maps before any knob on `chunk`, in the order of the tables.
    fn bases(&self, chunk: &shard::Shard) -> Result<ChunkBases> {
        let mut out: Vec<MethodBase> = frontier::rule_bases(chunk)
            .into_iter()
            .map(|(name, base)| {
                let shipped = match base {
                    Base::Inflow(_) => Knob::Inflow {
                        v_in: inflow::DEFAULT_V_IN,
                        steps: 0,
                    },
                    _ => Knob::Shift {
                        steps: 0,
                        dilate: false,
                    },
                };
                MethodBase::new(name, base, Some(shipped))
            })
            .collect();
        if let Some(model) = &self.float {
            match model.head {
                HeadKind::Map => out.push(MethodBase::new(
                    "float",
                    Base::Float(crate::float::head_bias_maps(model, chunk, &FLOAT_SHIFTS)?),
                    Some(Knob::HeadBias { logits: 0.0 }),
                )),
                HeadKind::Cdf { lambda } => {
                    let maps = crate::float::tradeoff_maps(model, chunk, &cdf_tradeoffs(lambda))?;
                    let floored = self.floor.then(|| {
                        let shipped = Knob::TradeoffFloor { lambda, steps: 0 };
                        MethodBase::new("float+cm", Base::CdfFloor(maps.clone()), Some(shipped))
                    });
                    out.push(MethodBase::new(
                        "float",
                        Base::Cdf(maps),
                        Some(Knob::Tradeoff { lambda }),
                    ));
                    out.extend(floored);
                }
            }
        }
        if let Some(int8) = &self.int8 {
            match int8.tradeoff() {
                None => out.push(MethodBase::new(
                    "int8",
                    Base::Int8(int8.predict_all(chunk, chunk.len())?),
                    Some(Knob::HeadOffset { eighths: 0 }),
                )),
                // A distributional blob moves by its trade-off, as the kernel would at each.
                Some(lambda) => {
                    let lambdas = cdf_tradeoffs(lambda);
                    let maps = int8.tradeoff_maps(chunk, &lambdas)?;
                    // Floored at each step count as the kernel floors, from the maps without the blob's own floor.
                    let floored = match (self.floor, &self.int8_unfloored) {
                        (false, _) => None,
                        (true, None) => Some(maps.clone()),
                        (true, Some(plain)) => Some(plain.tradeoff_maps(chunk, &lambdas)?),
                    };
                    out.push(MethodBase::new(
                        "int8",
                        Base::Cdf(maps),
                        Some(Knob::Tradeoff { lambda }),
                    ));
                    if let Some(maps) = floored {
                        let shipped = Knob::TradeoffFloor {
                            lambda,
                            steps: int8.floor().unwrap_or(0),
                        };
                        out.push(MethodBase::new("int8+cm", Base::CdfFloor(maps), Some(shipped)));
                    }
                }
            }
        }
        let mut rate_missing = false;
        if let Some(oracle) = &self.oracle {
            let (plain, by_rate) = oracle.bases(chunk);
            out.push(MethodBase::new("oracle", plain, None));
            if oracle.has_rate() {
                rate_missing = by_rate.is_none();
                let base = by_rate.unwrap_or_else(|| oracle.no_samples());
                out.push(MethodBase::new("oracle+rate", base, None));
            }
        }
        Ok(ChunkBases {
            methods: out,
            rate_missing,
        })
    }
}

/// One method's maps of a chunk before any knob, and its shipped knob.
struct MethodBase {
    name: String,
    base: Base,
    shipped: Option<Knob>,
}

impl MethodBase {
    fn new(name: impl Into<String>, base: Base, shipped: Option<Knob>) -> Self {
        Self {
            name: name.into(),
            base,
            shipped,
        }
    }
}

/// Every method's [`MethodBase`] on one chunk.
struct ChunkBases {
    methods: Vec<MethodBase>,
    /// `oracle+rate` could not be told the rate of some sample here (its base is then empty).
    rate_missing: bool,
}

/// What a set held, counted as it streamed by.
#[derive(Default)]
struct Tally {
    source: String,
    samples: usize,
}

impl FrontierArgs {
    /// Measures, prints and writes the frontier: both sets stream by in
    /// chunks ([`CHUNK_SAMPLES`]), so memory does not grow with them.
    pub fn run(&self) -> Result<()> {
        let mut json_out = PendingFile::create(&self.out.join("frontier.json"))?;
        let mut png_out = PendingFile::create(&self.out.join("frontier.png"))?;
        let mut svg_out = PendingFile::create(&self.out.join("frontier.svg"))?;
        // Both sets' shard files are listed before any work.
        shard::shard_paths(&self.calib)?;
        shard::shard_paths(&self.data)?;
        let float = self
            .float
            .as_ref()
            .map(|path| FloatModel::load(path, &candle_core::Device::Cpu))
            .transpose()?;
        if let (true, Some(model), Some(path)) = (self.floor, &float, &self.float) {
            if model.head == HeadKind::Map {
                bail!(
                    "--floor measures a distributional head; {} has the map head",
                    path.display()
                );
            }
        }
        let bytes = self.int8.as_ref().map(|path| read_blob(path)).transpose()?;
        let int8 = match (&bytes, &self.int8) {
            (Some(b), Some(path)) => Some(Int8::parse(b).with_context(|| path.display().to_string())?),
            _ => None,
        };
        if let (true, Some(blob), Some(path)) = (self.floor, &int8, &self.int8) {
            if blob.tradeoff().is_none() {
                bail!(
                    "--floor measures a distributional head; {} has the map head",
                    path.display()
                );
            }
        }
        let int8_unfloored = match &int8 {
            Some(blob) if self.floor && blob.floor().is_some() => Some(blob.with_floor(None)?),
            _ => None,
        };
        // The oracles' arrival tables are counted on the calibration set first.
        let oracle = if self.oracle {
            let mut tables = frontier::OracleTables::default();
            for chunk in shard::chunks(&self.calib, CHUNK_SAMPLES)? {
                tables.add(&chunk?);
            }
            Some(tables.decisions(&tradeoff_grid()))
        } else {
            None
        };
        let methods = Methods {
            float,
            int8,
            int8_unfloored,
            floor: self.floor,
            oracle,
        };
        let mut sums: Vec<(String, frontier::Sums, frontier::Sums)> = Vec::new();
        let mut trivial = crate::eval::metrics::Metrics::default();
        let mut tallies = [Tally::default(), Tally::default()];
        let mut rate_missing = false;
        for (set, dir) in [&self.calib, &self.data].into_iter().enumerate() {
            for chunk in shard::chunks(dir, CHUNK_SAMPLES)? {
                let chunk = chunk?;
                let tally = &mut tallies[set];
                if tally.source.is_empty() {
                    tally.source.clone_from(&chunk.source);
                }
                tally.samples += chunk.len();
                let bases = methods.bases(&chunk)?;
                rate_missing |= bases.rate_missing;
                if sums.is_empty() {
                    sums = bases
                        .methods
                        .iter()
                        .map(|m| {
                            let new = || frontier::Sums::new(&m.base, m.shipped);
                            (m.name.clone(), new(), new())
                        })
                        .collect();
                }
                for ((_, calib, val), m) in sums.iter_mut().zip(&bases.methods) {
                    if set == 0 { calib } else { val }.add(&m.base, &chunk);
                }
                if set == 1 {
                    trivial = trivial.merge(&frontier::trivial_metrics(&chunk));
                }
            }
        }
        if tallies.iter().any(|t| t.samples == 0) {
            bail!("the calibration and validation sets must hold samples");
        }
        let has_rate = methods.oracle.as_ref().is_some_and(|o| o.has_rate()) && !rate_missing;
        if self.oracle && !has_rate {
            println!(
                "oracle+rate left out: {} or {} holds samples of no simulated scene, so no arrival rate to tell",
                self.calib.display(),
                self.data.display()
            );
        }
        let curves: Vec<frontier::Curve> = sums
            .iter()
            .filter(|(name, _, _)| has_rate || name != "oracle+rate")
            .map(|(name, calib, val)| frontier::curve_of_sums(name, calib, val))
            .collect();
        let trivial = trivial.row();
        let [calib_tally, val_tally] = &tallies;
        println!(
            "calibration {} ({} samples), validation {} ({} samples)\n",
            self.calib.display(),
            calib_tally.samples,
            self.data.display(),
            val_tally.samples
        );
        print!("{}", frontier::format_tables(&curves, &trivial));
        let set = |path: &PathBuf, tally: &Tally| frontier::SetReport {
            path: path.display().to_string(),
            source: tally.source.clone(),
            samples: tally.samples,
        };
        let picture = frontier::plot(&curves)?;
        svg_out.set(frontier::plot_svg(&curves)?.as_bytes())?;
        let json = frontier::FrontierReport {
            calib: set(&self.calib, calib_tally),
            val: set(&self.data, val_tally),
            budgets: frontier::BUDGETS.to_vec(),
            mr_targets: frontier::MR_TARGETS.to_vec(),
            trivial,
            curves,
        };
        json_out.set(serde_json::to_string_pretty(&json)?.as_bytes())?;
        png_out.fill(|w| picture.write_png(w))?;
        persist_all([Some(json_out), Some(png_out), Some(svg_out)])?;
        println!(
            "wrote {}, {} and {}",
            self.out.join("frontier.json").display(),
            self.out.join("frontier.png").display(),
            self.out.join("frontier.svg").display()
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::cdf_tradeoffs;

    #[test]
    fn the_tradeoffs_read_every_step_of_the_cliff() {
        let own = 2.21e-3;
        let lambdas = cdf_tradeoffs(own);
        assert!(lambdas.windows(2).all(|w| w[0] < w[1]), "sorted, no repeats");
        assert!(lambdas.contains(&own));
        assert_eq!((lambdas[0], *lambdas.last().unwrap()), (1e-4, 0.1));
        // Between the thresholds 1/(C - k) and 1/(C - k - 1) of cells sure
        // to be occupied at step k and k + 1 there is a trade-off to read.
        let c = eomap::geometry::T as f64 + 1.0;
        for k in 0..16 {
            let (lo, hi) = (1.0 / (c - k as f64), 1.0 / (c - k as f64 - 1.0));
            assert!(lambdas.iter().any(|&l| lo < l && l < hi), "none between {lo} and {hi}");
        }
    }
}
