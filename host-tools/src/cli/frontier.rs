//! `eomap frontier`: every method's MR–aggressiveness trade-off, operating
//! points chosen on a calibration set and read on a validation set.

use crate::data::shard;
use crate::eval::frontier;
use crate::eval::methods::{read_blob, Int8};
use crate::float::model::{FloatModel, HeadKind};
use crate::io::{persist_all, PendingFile};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;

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
    /// step moved 0-4 steps earlier, the prior dilated by 0-2 cells,
    /// `ops::floor`), the floor chosen with the trade-off per budget on the
    /// calibration set. The kernel sets it with `Weights::with_floor`;
    /// `quantize --floor S [--floor-dilation CELLS]` writes it into a blob.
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

impl FrontierArgs {
    /// Measures ([`frontier::measure`]), prints and writes the frontier.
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
        let oracle = self
            .oracle
            .then(|| frontier::oracle_decisions(&self.calib))
            .transpose()?;
        let methods = frontier::Methods {
            float: float.as_ref().map(|m| m as &dyn frontier::FloatMaps),
            int8,
            int8_unfloored,
            floor: self.floor,
            oracle,
        };
        let measured = frontier::measure(&self.calib, &self.data, &methods)?;
        if measured.rate_left_out {
            println!(
                "oracle+rate left out: {} or {} holds samples of no simulated scene, so no arrival rate to tell",
                self.calib.display(),
                self.data.display()
            );
        }
        let json = measured.report;
        println!(
            "calibration {} ({} samples), validation {} ({} samples)\n",
            self.calib.display(),
            json.calib.samples,
            self.data.display(),
            json.val.samples
        );
        print!("{}", frontier::format_tables(&json.curves, &json.trivial));
        let picture = frontier::plot(&json.curves)?;
        svg_out.set(frontier::plot_svg(&json.curves)?.as_bytes())?;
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
