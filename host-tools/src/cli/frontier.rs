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
use serde::Serialize;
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
/// `frontier.json` and `frontier.png` in OUT.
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
    /// Folder for frontier.json and frontier.png.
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

#[derive(Serialize)]
struct FrontierJson<'a> {
    calib: SetJson,
    val: SetJson,
    budgets: &'a [f64],
    mr_targets: &'a [f64],
    trivial: crate::eval::metrics::Row,
    curves: &'a [frontier::Curve],
}

#[derive(Serialize)]
struct SetJson {
    path: String,
    source: String,
    samples: usize,
}

impl FrontierArgs {
    /// Measures, prints and writes the frontier.
    pub fn run(&self) -> Result<()> {
        let mut json_out = PendingFile::create(&self.out.join("frontier.json"))?;
        let mut png_out = PendingFile::create(&self.out.join("frontier.png"))?;
        let calib = shard::read_dir(&self.calib)?;
        let val = shard::read_dir(&self.data)?;
        if calib.is_empty() || val.is_empty() {
            bail!("the calibration and validation sets must hold samples");
        }
        let mut methods: Vec<(String, Base, Base, Option<Knob>)> = Vec::new();
        let mut floored = None;
        for ((name, c), (_, v)) in frontier::rule_bases(&calib).into_iter().zip(frontier::rule_bases(&val)) {
            let shipped = match c {
                Base::Inflow(_) => Knob::Inflow {
                    v_in: inflow::DEFAULT_V_IN,
                    steps: 0,
                },
                _ => Knob::Shift {
                    steps: 0,
                    dilate: false,
                },
            };
            methods.push((name, c, v, Some(shipped)));
        }
        if let Some(path) = &self.float {
            let model = FloatModel::load(path, &candle_core::Device::Cpu)?;
            if self.floor && model.head == HeadKind::Map {
                bail!(
                    "--floor measures a distributional head; {} has the map head",
                    path.display()
                );
            }
            methods.push(match model.head {
                HeadKind::Map => {
                    let maps = |data: &shard::Shard| crate::float::head_bias_maps(&model, data, &FLOAT_SHIFTS);
                    (
                        "float".into(),
                        Base::Float(maps(&calib)?),
                        Base::Float(maps(&val)?),
                        Some(Knob::HeadBias { logits: 0.0 }),
                    )
                }
                HeadKind::Cdf { lambda } => {
                    let lambdas = cdf_tradeoffs(lambda);
                    let maps = |data: &shard::Shard| crate::float::tradeoff_maps(&model, data, &lambdas);
                    let (c, v) = (maps(&calib)?, maps(&val)?);
                    if self.floor {
                        floored = Some((
                            "float+cm".to_string(),
                            Base::CdfFloor(c.clone()),
                            Base::CdfFloor(v.clone()),
                            Some(Knob::TradeoffFloor { lambda, steps: 0 }),
                        ));
                    }
                    (
                        "float".into(),
                        Base::Cdf(c),
                        Base::Cdf(v),
                        Some(Knob::Tradeoff { lambda }),
                    )
                }
            });
        }
        methods.extend(floored);
        if let Some(path) = &self.int8 {
            let bytes = read_blob(path)?;
            let int8 = Int8::parse(&bytes).with_context(|| path.display().to_string())?;
            match int8.tradeoff() {
                None if self.floor => {
                    bail!(
                        "--floor measures a distributional head; {} has the map head",
                        path.display()
                    )
                }
                None => methods.push((
                    "int8".into(),
                    Base::Int8(int8.predict_all(&calib, calib.len())?),
                    Base::Int8(int8.predict_all(&val, val.len())?),
                    Some(Knob::HeadOffset { eighths: 0 }),
                )),
                // A distributional blob moves by its trade-off, as the kernel would at each.
                Some(lambda) => {
                    let lambdas = cdf_tradeoffs(lambda);
                    let maps = |m: &Int8| -> Result<_> {
                        Ok((m.tradeoff_maps(&calib, &lambdas)?, m.tradeoff_maps(&val, &lambdas)?))
                    };
                    let (c, v) = maps(&int8)?;
                    // Floored at each step count as the kernel floors, from the maps without the blob's own floor.
                    let floored = if !self.floor {
                        None
                    } else {
                        let (pc, pv) = match int8.floor() {
                            None => (c.clone(), v.clone()),
                            Some(_) => maps(&int8.with_floor(None)?)?,
                        };
                        let shipped = Knob::TradeoffFloor {
                            lambda,
                            steps: int8.floor().unwrap_or(0),
                        };
                        Some(("int8+cm".into(), Base::CdfFloor(pc), Base::CdfFloor(pv), Some(shipped)))
                    };
                    methods.push((
                        "int8".into(),
                        Base::Cdf(c),
                        Base::Cdf(v),
                        Some(Knob::Tradeoff { lambda }),
                    ));
                    methods.extend(floored);
                }
            }
        }
        if self.oracle {
            let oracles = frontier::oracle_bases(&calib, &val, &tradeoff_grid());
            let (c, v) = oracles.plain;
            methods.push(("oracle".into(), c, v, None));
            match oracles.by_rate {
                Some((c, v)) => methods.push(("oracle+rate".into(), c, v, None)),
                None => println!(
                    "oracle+rate left out: {} or {} holds samples of no simulated scene, so no arrival rate to tell",
                    self.calib.display(),
                    self.data.display()
                ),
            }
        }
        let curves: Vec<frontier::Curve> = methods
            .iter()
            .map(|(name, c, v, shipped)| frontier::curve(name, (c, &calib), (v, &val), *shipped))
            .collect();
        let trivial = frontier::trivial_row(&val);
        println!(
            "calibration {} ({} samples), validation {} ({} samples)\n",
            self.calib.display(),
            calib.len(),
            self.data.display(),
            val.len()
        );
        print!("{}", frontier::format_tables(&curves, &trivial));
        let set = |path: &PathBuf, data: &shard::Shard| SetJson {
            path: path.display().to_string(),
            source: data.source.clone(),
            samples: data.len(),
        };
        let json = FrontierJson {
            calib: set(&self.calib, &calib),
            val: set(&self.data, &val),
            budgets: &frontier::BUDGETS,
            mr_targets: &frontier::MR_TARGETS,
            trivial,
            curves: &curves,
        };
        json_out.set(serde_json::to_string_pretty(&json)?.as_bytes())?;
        let picture = frontier::plot(&curves);
        png_out.fill(|w| picture.write_png(w))?;
        persist_all([Some(json_out), Some(png_out)])?;
        println!(
            "wrote {} and {}",
            self.out.join("frontier.json").display(),
            self.out.join("frontier.png").display()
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
