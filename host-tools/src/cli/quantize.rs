//! `eomap quantize`: float weights to the kernel's blob (int8 weights, 12- or 16-bit activations by default), with the report.

use crate::data::shard;
use crate::float::model::FloatModel;
use crate::io::PendingFile;
use crate::quantize::{default_grids, Options, SAFE_LATER_PERCENT};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;

/// `eomap quantize`.
#[derive(Args, Clone, Debug)]
pub struct QuantizeArgs {
    /// Float weights (safetensors).
    #[arg(long)]
    pub weights: PathBuf,
    /// Calibration data directory.
    #[arg(long)]
    pub calib: PathBuf,
    /// Where the blob goes.
    #[arg(long)]
    pub out: PathBuf,
    /// Sign the blob with this secret key: OUT.sig is written beside it (`eomap sign`).
    #[arg(long)]
    pub sign: Option<PathBuf>,
    /// Lower the head so int8 is later than float on at most 0.1% of calibration cells.
    #[arg(long, conflicts_with = "max_later")]
    pub safe: bool,
    /// Lower the head so int8 is later than float on at most this share (%) of calibration cells
    /// (default: no offset, the head as float gives it).
    #[arg(long, value_parser = crate::flags::share_percent)]
    pub max_later: Option<f64>,
    /// Bits of the head's table index: 2^bits entries (8 is an int8 logit; up to 12 for a map
    /// head, 14 for a distributional one, whose table is read 8 bits finer, interpolated) [default: 12]
    #[arg(long, value_parser = clap::value_parser!(u32).range(8..=14))]
    pub head_bits: Option<u32>,
    /// Bits of every activation, 8 to 16: 8 is TFLite's int8; on the default the map follows
    /// float cell by cell (the kernel holds every activation in an i16 either way; above 13 bits
    /// a convolution whose weights could overflow its accumulator is refused)
    /// [default: 12 for a map head, 16 for a distributional one]
    #[arg(long, value_parser = clap::value_parser!(u8).range(8..=16))]
    pub activation_bits: Option<u8>,
    /// Widen every activation range by this factor about 0 (1 to 4): room for activations past
    /// what calibration saw, at the cost of coarser steps (1: the ranges as calibrated).
    #[arg(long, default_value_t = crate::quantize::calibrate::DEFAULT_HEADROOM, value_parser = crate::flags::range_headroom)]
    pub range_headroom: f32,
    /// Calibration samples used at most.
    #[arg(long, default_value_t = 512, value_parser = crate::flags::at_least_one)]
    pub limit: usize,
    /// Also report the map with these layers' activations 4 bits finer than the blob's over
    /// their observed min..max and every other layer at the blob's width (spec names,
    /// comma-separated, or `all`): what wider activations on just those layers would buy. The
    /// blob is the same either way.
    #[arg(long, value_delimiter = ',', value_name = "LAYERS")]
    pub wide_activations: Vec<String>,
    /// Write the physics floor into the blob (distributional head only): its
    /// map never later than the prior channel's step moved STEPS earlier
    /// (`eomap::ops::floor`; `eomap frontier --floor` measures where it
    /// helps). The report below is of the network, without the floor.
    #[arg(long, value_name = "STEPS", value_parser = clap::value_parser!(u8).range(0..=30))]
    pub floor: Option<u8>,
    /// With --floor: dilate the prior by CELLS first, each pass each cell
    /// capped by the steps of its 3x3 drivable neighbours too (the physics
    /// baselines' dilation).
    #[arg(long, value_name = "CELLS", requires = "floor", default_value_t = 0,
          value_parser = clap::value_parser!(u8).range(0..=eomap::ops::floor::MAX_DILATION as i64))]
    pub floor_dilation: u8,
    /// The distributional head's tie margin `DELTA,PER_STEP`, probabilities in [0, 1]: the map is
    /// the earliest step whose expected cost is within DELTA + PER_STEP x (steps earlier) of the
    /// lowest (`eomap::ops::cdf_head`); `0,0` for none [default: of those tried that keep int8
    /// never later than float on the decided cells of --tie-calib (or the calibration set), the
    /// one of least aggressiveness]
    #[arg(long, value_name = "DELTA,PER_STEP", value_parser = tie_margin)]
    pub tie_margin: Option<eomap::ops::cdf_head::TieMargin>,
    /// Choose (or, with --tie-margin, measure) the tie margin on every sample of this data
    /// directory instead of on --calib's first --limit: the margin guards against rare near
    /// ties, a cell in a million, which a few hundred samples may not show (`weights/MODEL.md`
    /// uses `tune60`) [default: --calib]
    #[arg(long, value_name = "DIR")]
    pub tie_calib: Option<PathBuf>,
}

/// A tie margin `DELTA,PER_STEP`, each in `[0, 1]`, as the kernel's `Q24`.
fn tie_margin(s: &str) -> Result<eomap::ops::cdf_head::TieMargin, String> {
    let (base, per_step) = s
        .split_once(',')
        .ok_or_else(|| format!("must be DELTA,PER_STEP, not {s}"))?;
    let real = |x: &str| x.trim().parse::<f64>().map_err(|e| format!("{x}: not a number: {e}"));
    eomap::ops::cdf_head::TieMargin::from_real(real(base)?, real(per_step)?)
        .ok_or_else(|| format!("each part must be in [0, 1], not {s}"))
}

impl QuantizeArgs {
    /// Quantizes and writes the blob.
    pub fn run(&self) -> Result<()> {
        let (weights, calib, out) = (self.weights.as_path(), self.calib.as_path(), self.out.as_path());
        let wide = if self.wide_activations.is_empty() {
            None
        } else {
            Some(crate::quantize::report::parse_wide(&self.wide_activations).context("--wide-activations")?)
        };
        let mut pending = PendingFile::create(out)?;
        let mut pending_sig = PendingFile::create_optional(
            self.sign
                .as_ref()
                .map(|_| crate::signing::signature_path(out))
                .as_deref(),
        )?;
        if let Some(key) = &self.sign {
            crate::signing::read_secret_key(key)?; // a bad key fails before the work
        }
        let model = FloatModel::load(weights, &candle_core::Device::Cpu)?;
        let (default_activation_bits, default_head_bits) = default_grids(model.head);
        let activation_bits = match self.activation_bits {
            None => default_activation_bits,
            Some(bits) => eomap::ops::ActivationBits::new(bits).with_context(|| format!("--activation-bits {bits}"))?,
        };
        let options = Options {
            wide,
            activation_bits,
            headroom: self.range_headroom,
            limit: self.limit,
            head_bits: self.head_bits.unwrap_or(default_head_bits),
            max_later: if self.safe {
                Some(SAFE_LATER_PERCENT)
            } else {
                self.max_later
            },
            tie_margin: self.tie_margin,
        };
        crate::quantize::ensure_whole_network(&model).with_context(|| format!("quantizing {}", weights.display()))?;
        let data = shard::read_dir(calib)?;
        if data.is_empty() {
            bail!("the calibration set {} is empty", calib.display());
        }
        for (given, flag) in [
            (self.floor.is_some(), "--floor"),
            (self.tie_margin.is_some(), "--tie-margin"),
        ] {
            if given && model.head.kind() != eomap::arch::HeadKind::Distribution {
                bail!(
                    "{flag} needs a distributional head; {} has the map head",
                    weights.display()
                );
            }
        }
        let tie_set = match &self.tie_calib {
            Some(dir) => {
                if model.head.kind() != eomap::arch::HeadKind::Distribution {
                    bail!(
                        "--tie-calib needs a distributional head; {} has the map head",
                        weights.display()
                    );
                }
                Some(shard::read_dir(dir).with_context(|| format!("--tie-calib {}", dir.display()))?)
            }
            None => None,
        };
        let q = crate::quantize::quantize_with_tie_set(&model, &data, tie_set.as_ref(), options)?;
        let floor = self.floor.map(|steps| eomap::ops::floor::Floor {
            steps,
            dilation: self.floor_dilation,
        });
        let blob = match floor {
            Some(floor) => crate::quantize::with_floor(&q.blob, Some(floor))?,
            None => q.blob.clone(),
        };
        pending.set(&blob)?;
        if let (Some(key), Some(sig)) = (&self.sign, pending_sig.as_mut()) {
            sig.set(&crate::signing::sign(&blob, key)?)?;
        }
        pending.persist()?;
        crate::io::persist_all([pending_sig])?;
        if let Some(sig) = self.sign.as_ref().map(|_| crate::signing::signature_path(out)) {
            println!("signed: {}", sig.display());
        }
        if let Some(floor) = floor {
            println!(
                "physics floor written ({}): the map never later than the prior's step moved that many steps earlier",
                crate::eval::frontier::describe_floor(floor)
            );
        }
        let bits = activation_bits.bits();
        println!(
            "{bits}-bit activation ranges tried on {} calibration samples (head table of {} entries, no offset):",
            data.len().min(options.limit),
            q.head_len
        );
        println!(
            "{:<12} {:<16} {:>12} {:>14} {:>16}",
            "ranges", "bias correction", "within 1 %", "later %", "mean |diff| st"
        );
        for t in &q.tried {
            let kept = if *t == q.kept { "  <- kept" } else { "" };
            let corrected = if t.bias_corrected { "yes" } else { "no" };
            println!(
                "{:<12} {:<16} {:>12.2} {:>14.3} {:>16.4}{kept}",
                format!("{:?}", t.method),
                corrected,
                t.within_one,
                t.later,
                t.mean_diff
            );
        }
        let c = &q.offset_cost;
        if let Some(target) = options.max_later {
            println!(
                "head table lowered by {}/8 steps: the blob later than float on {:.3}% of decided calibration cells (target {target}%, {:.3}% without)",
                q.head_offset, c.later.1, c.later.0
            );
        }
        if let Some(t) = &q.tie {
            print_tie_margin(t, self.tie_margin.is_some(), self.tie_calib.as_deref());
        }
        println!("calibration {}", q.agreement.describe());
        println!(
            "{:<14} {:>7} {:>7} {:>7} {:>7} {:>7}",
            "calibration", "MR %", "Aggr", "UR0.3", "UR0.5", "UR0.7"
        );
        let rows: &[(&str, crate::eval::metrics::Row)] = if q.head_offset > 0 {
            &[("float", c.float), ("blob, no offset", c.plain), ("blob", c.offset)]
        } else {
            &[("float", c.float), ("blob", c.offset)]
        };
        for (name, r) in rows {
            println!(
                "{name:<14} {:>7.3} {:>7.3} {:>7.1} {:>7.1} {:>7.1}",
                r.mr, r.aggressiveness, r.ur_03, r.ur_05, r.ur_07
            );
        }
        if q.head_offset > 0 {
            println!(
                "the offset costs {:+.3} aggressiveness and moves MR by {:+.3} points",
                c.offset.aggressiveness - c.plain.aggressiveness,
                c.offset.mr - c.plain.mr
            );
        }
        println!(
            "per layer: the blob's {bits}-bit output against float (SQNR), and the map with only this layer rounded to its grid"
        );
        println!(
            "{:<8} {:>12} {:>6} {:>10} {:>16} {:>14}",
            "layer", "scale", "zp", "SQNR dB", "alone: within 1", "later by >1"
        );
        for l in &q.layers {
            let (scale, zp) = l.output.map_or((String::from("-"), String::from("-")), |p| {
                (format!("{:.6}", p.scale), p.zero_point.to_string())
            });
            let sqnr = l.sqnr_db.map_or(String::from("-"), |v| format!("{v:.1}"));
            let (within, later) = l.alone.as_ref().map_or((String::from("-"), String::from("-")), |a| {
                (
                    format!("{:.2} %", a.within_percent(1)),
                    format!("{:.3} %", a.later_by_more_than_percent(1)),
                )
            });
            println!(
                "{:<8} {:>12} {:>6} {:>10} {:>16} {:>14}",
                l.name, scale, zp, sqnr, within, later
            );
        }
        println!(
            "each rounding on every layer at once, the rest float (the head's index float): the map against float"
        );
        println!("{:<52} {:>16} {:>14}", "rounding", "within 1 code", "later by >1");
        let s = &q.sources;
        let finer = bits + crate::quantize::report::FINER_BITS;
        for (what, a) in [
            (
                "weights to int8 per channel, biases as the blob's".to_string(),
                &s.weights,
            ),
            (format!("activations to their {bits}-bit grids"), &s.activations),
            (format!("activations to {finer} bits, the same ranges"), &s.finer),
            (
                format!("activations to {finer} bits, observed min..max"),
                &s.finer_full_range,
            ),
        ] {
            println!(
                "{what:<52} {:>14.2} % {:>12.3} %",
                a.within_percent(1),
                a.later_by_more_than_percent(1)
            );
        }
        if let (Some(a), Some(wide)) = (&s.wide, &wide) {
            let names: Vec<&str> = eomap::arch::LAYERS
                .iter()
                .zip(wide)
                .filter(|(_, w)| **w)
                .map(|(l, _)| l.name)
                .collect();
            println!(
                "{:<52} {:>14.2} % {:>12.3} %",
                format!("{finer} bits (min..max) on {}, {bits} elsewhere", names.len()),
                a.within_percent(1),
                a.later_by_more_than_percent(1)
            );
            println!("  (the {finer}-bit layers: {})", names.join(" "));
        }
        println!("wrote {} ({} bytes)", out.display(), q.blob.len());
        Ok(())
    }
}

/// What the tie margin bought and cost on the set it was chosen on (`set`,
/// or the calibration set); `given`: the margin is the one `--tie-margin`
/// fixed, not the one chosen.
fn print_tie_margin(t: &crate::quantize::tie::Choice, given: bool, set: Option<&std::path::Path>) {
    let (none, chosen) = (&t.none, &t.chosen);
    let one = eomap::ops::cdf_head::MAX_TIE_MARGIN as f64;
    let how = if given {
        if t.met {
            "as --tie-margin gives it, never later than float"
        } else {
            "as --tie-margin gives it, NOT never later than float"
        }
    } else if t.met {
        "of those tried never later than float, the least aggressive"
    } else {
        "NOT never later: none tried is; the least often later"
    };
    let (base, per_step) = (chosen.margin.base, chosen.margin.per_step);
    let cells = match set {
        Some(dir) => format!("the decided cells of {}", dir.display()),
        None => "the decided calibration cells".to_string(),
    };
    println!(
        "tie margin δ {:.3e} + {:.3e} a step (Q24 {base}, {per_step}), {how} on {cells}:",
        base as f64 / one,
        per_step as f64 / one,
    );
    println!(
        "  margins tried within check's bar (later on <= {}%, by <= {} codes), least aggressive first (int8 - float):",
        crate::quantize::tie::MAX_LATER_PERCENT,
        crate::quantize::tie::MAX_LATER_CODES
    );
    let mut meeting: Vec<_> = t.tried.iter().filter(|r| r.meets_bar()).collect();
    meeting.sort_by(|a, b| a.int8.aggressiveness.total_cmp(&b.int8.aggressiveness));
    for r in meeting.iter().take(6) {
        println!(
            "  Q24 {:>5} + {:>5} a step: later {:.4}%, most later {:>3} codes, same step {:.2}%, aggressiveness {:+.4}, MR {:+.4}",
            r.margin.base,
            r.margin.per_step,
            r.later,
            r.most_later_codes,
            r.same_step,
            r.int8.aggressiveness - t.float.aggressiveness,
            r.int8.mr - t.float.mr
        );
    }
    println!(
        "  later {:.4}% -> {:.4}%, most later {} -> {} codes, same step {:.2}% -> {:.2}%",
        none.later, chosen.later, none.most_later_codes, chosen.most_later_codes, none.same_step, chosen.same_step
    );
    println!(
        "  int8 - float: aggressiveness {:+.4} -> {:+.4}, MR {:+.4} -> {:+.4} points",
        none.int8.aggressiveness - t.float.aggressiveness,
        chosen.int8.aggressiveness - t.float.aggressiveness,
        none.int8.mr - t.float.mr,
        chosen.int8.mr - t.float.mr
    );
    // The lean that keeps calibration never later can move more cells than
    // `check` lets through: say so here, not at the user's CI.
    let same_step_bar = crate::eval::agreement::SAME_STEP_PERCENT;
    if chosen.same_step < same_step_bar {
        println!(
            "  WARNING: same step on {:.2}% of calibration cells, under `check`'s {same_step_bar}%: `check` will likely fail; \
             read the margins listed above on decision data and fix one with --tie-margin DELTA,PER_STEP (Q24 / 2^24)",
            chosen.same_step
        );
    }
}
