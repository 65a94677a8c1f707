//! Which methods a frontier reads, and the frontier measured as both sets
//! stream by: the physics baselines and `ci` always; a float model (through
//! [`FloatMaps`]), the int8 blob and their floored forms; the seen-future
//! oracles.

use super::{
    curve_of_sums, rule_bases, trivial_metrics, Base, Curve, FrontierReport, Knob, OracleDecisions, OracleTables,
    SetReport, Sums, BUDGETS, MR_TARGETS,
};
use crate::data::shard::{self, Shard};
use crate::eval::inflow;
use crate::eval::methods::Int8;
use crate::eval::metrics::Metrics;
use anyhow::{bail, Result};
use std::path::Path;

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

/// Samples per chunk: `frontier` holds one chunk's maps at a time, and
/// each knob's sums ([`frontier::Sums`]), whatever the sets' sizes.
pub const CHUNK_SAMPLES: usize = 256;

/// A float model on the frontier: the maps it makes at each knob (the
/// float layer implements it for its U-Net; the frontier sits below it).
pub trait FloatMaps: Sync {
    /// Its distributional head's own trade-off, or `None` for the map head.
    fn own_tradeoff(&self) -> Option<f64>;
    /// Its maps at each head-bias shift (a map head).
    fn head_bias_maps(&self, data: &Shard, shifts: &[f64]) -> Result<Vec<(f64, Vec<Vec<u8>>)>>;
    /// Its maps at each trade-off (a distributional head).
    fn tradeoff_maps(&self, data: &Shard, lambdas: &[f64]) -> Result<Vec<(f64, Vec<Vec<u8>>)>>;
}

/// The methods a frontier reads, ready to make their maps chunk by chunk:
/// the physics baselines and `ci` always, the models and the oracle when given.
pub struct Methods<'a> {
    /// The float model.
    pub float: Option<&'a dyn FloatMaps>,
    /// The int8 blob.
    pub int8: Option<Int8<'a>>,
    /// The int8 blob without its own floor, for `int8+cm` (`None`: the blob has none).
    pub int8_unfloored: Option<Int8<'a>>,
    /// Also the distributional models with the physics floor (`float+cm`, `int8+cm`).
    pub floor: bool,
    /// The seen-future oracle's decisions (counted on the calibration set).
    pub oracle: Option<OracleDecisions>,
}

impl Methods<'_> {
    /// Every method's maps before any knob on `chunk`, in the order of the tables.
    fn bases(&self, chunk: &Shard) -> Result<ChunkBases> {
        let mut out: Vec<MethodBase> = rule_bases(chunk)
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
        if let Some(model) = self.float {
            match model.own_tradeoff() {
                None => out.push(MethodBase::new(
                    "float",
                    Base::Float(model.head_bias_maps(chunk, &FLOAT_SHIFTS)?),
                    Some(Knob::HeadBias { logits: 0.0 }),
                )),
                Some(lambda) => {
                    let maps = model.tradeoff_maps(chunk, &cdf_tradeoffs(lambda))?;
                    let floored = self.floor.then(|| {
                        let shipped = Knob::TradeoffFloor {
                            lambda,
                            steps: 0,
                            dilation: 0,
                        };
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
                        let floor = int8.floor().unwrap_or(eomap::ops::floor::Floor::plain(0));
                        let shipped = Knob::TradeoffFloor {
                            lambda,
                            steps: floor.steps,
                            dilation: floor.dilation,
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

/// What [`measure`] read: the frontier, and whether `oracle+rate` was left
/// out for want of the arrival rate (a set not all simulated).
pub struct Measured {
    /// Both sets and every method's curve.
    pub report: FrontierReport,
    /// `oracle+rate` was asked for (`--oracle`) but some sample names no simulated scene.
    pub rate_left_out: bool,
}

/// Every method's frontier: operating points chosen on `calib`, read on
/// `val`, both sets streamed by in chunks of [`CHUNK_SAMPLES`], so memory
/// does not grow with them.
pub fn measure(calib: &Path, val: &Path, methods: &Methods<'_>) -> Result<Measured> {
    let mut sums: Vec<(String, Sums, Sums)> = Vec::new();
    let mut trivial = Metrics::default();
    let mut tallies = [Tally::default(), Tally::default()];
    let mut rate_missing = false;
    for (set, dir) in [calib, val].into_iter().enumerate() {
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
                        let new = || Sums::new(&m.base, m.shipped);
                        (m.name.clone(), new(), new())
                    })
                    .collect();
            }
            for ((_, c, v), m) in sums.iter_mut().zip(&bases.methods) {
                if set == 0 { c } else { v }.add(&m.base, &chunk);
            }
            if set == 1 {
                trivial = trivial.merge(&trivial_metrics(&chunk));
            }
        }
    }
    if tallies.iter().any(|t| t.samples == 0) {
        bail!("the calibration and validation sets must hold samples");
    }
    let has_rate = methods.oracle.as_ref().is_some_and(|o| o.has_rate()) && !rate_missing;
    let curves: Vec<Curve> = sums
        .iter()
        .filter(|(name, _, _)| has_rate || name != "oracle+rate")
        .map(|(name, c, v)| curve_of_sums(name, c, v))
        .collect();
    let [calib_tally, val_tally] = tallies;
    let set = |path: &Path, tally: Tally| SetReport {
        path: path.display().to_string(),
        source: tally.source,
        samples: tally.samples,
    };
    Ok(Measured {
        report: FrontierReport {
            calib: set(calib, calib_tally),
            val: set(val, val_tally),
            budgets: BUDGETS.to_vec(),
            mr_targets: MR_TARGETS.to_vec(),
            trivial: trivial.row(),
            curves,
        },
        rate_left_out: methods.oracle.is_some() && !has_rate,
    })
}

/// The oracles' arrival tables, counted on the calibration set `calib` chunk by chunk.
pub fn oracle_decisions(calib: &Path) -> Result<OracleDecisions> {
    let mut tables = OracleTables::default();
    for chunk in shard::chunks(calib, CHUNK_SAMPLES)? {
        tables.add(&chunk?);
    }
    Ok(tables.decisions(&tradeoff_grid()))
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
