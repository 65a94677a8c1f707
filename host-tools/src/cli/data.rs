//! `eomap simulate`, `import` (and its alias `import-womd`) and `samples`: data sets from scenes.

use crate::data::dataset::{stream_samples, PendingDataset};
use crate::data::import::{self, Format};
use crate::data::sample::{make_sample, Sample};
use crate::data::sim::{hide_occluded, sample_times, simulate_scene};
use crate::data::world::WorldScene;
use crate::io::{persist_all, PendingFile};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::time::Instant;

/// `eomap simulate`: scenes are simulated and written shard by shard, so
/// memory stays flat in `scenes`; the outputs appear together at the end.
#[derive(Args, Clone, Debug)]
pub struct SimulateArgs {
    /// Number of scenes.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    pub scenes: u64,
    /// Random seed: the same seed gives the same data.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output directory for the shards.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the world scenes as JSON lines here.
    #[arg(long)]
    pub scenes_out: Option<PathBuf>,
    /// Samples per shard file.
    #[arg(long, default_value_t = 4096, value_parser = crate::flags::shard_size)]
    pub shard_size: usize,
    /// Hide from the car the road users it cannot see (behind others, by
    /// line of sight from its centre): they stay in the ground truth, and one
    /// hidden through the whole history is an unseen vehicle
    /// (`data::sim::occlusion`).
    #[arg(long)]
    pub occlusion: bool,
}

impl SimulateArgs {
    /// Simulates and writes the data set.
    pub fn run(&self) -> Result<()> {
        let (scenes, seed, out) = (self.scenes, self.seed, self.out.as_path());
        let occlusion = if self.occlusion { " --occlusion" } else { "" };
        let source = format!("eomap simulate --scenes {scenes} --seed {seed}{occlusion}");
        let mut data = PendingDataset::create(out, self.shard_size, &source, Some(seed))?;
        let mut worlds_out = PendingFile::create_optional(self.scenes_out.as_deref())?;
        let start = Instant::now();
        let worlds = (0..scenes).map(|i| {
            let mut world = simulate_scene(seed, i);
            if self.occlusion {
                hide_occluded(&mut world);
            }
            Ok(world)
        });
        let samples_of = |world: &WorldScene| -> Vec<Sample> {
            sample_times(world)
                .into_iter()
                .filter_map(|t| make_sample(world, t))
                .collect()
        };
        let progress = crate::progress(scenes, "simulate");
        let (_, tally) = stream_samples(worlds, samples_of, &mut data, worlds_out.as_mut(), &progress)?;
        if tally.samples == 0 {
            bail!("the simulation produced no sample");
        }
        let elapsed = start.elapsed().as_secs_f64();
        data.persist()?;
        persist_all([worlds_out])?;
        println!(
            "{} samples from {scenes} scenes in {elapsed:.1} s ({:.0} samples/s); {:.1}% with unseen vehicles; written to {}",
            tally.samples,
            tally.samples as f64 / elapsed,
            tally.unseen_share(),
            out.display()
        );
        Ok(())
    }
}

/// `eomap import`: recorded traffic of any format `data::import` reads, a
/// scenario at a time (memory: a batch of scenarios and one shard), the
/// outputs appearing together at the end.
#[derive(Args, Clone, Debug)]
pub struct ImportArgs {
    /// Files or directories (a directory stands for the files under it; an
    /// Argoverse 2 log or forecasting scenario directory is one input).
    #[arg(long, num_args = 1.., required = true)]
    pub input: Vec<PathBuf>,
    /// Output directory for the shards.
    #[arg(long)]
    pub out: PathBuf,
    /// The inputs' format; `auto` tells each file's from its contents.
    #[arg(long, default_value = "auto", value_parser = parse_format)]
    pub format: FormatChoice,
    /// Steps (0.1 s) between the present frames of consecutive samples.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=1000))]
    pub stride: u64,
    /// Egos per scenario where the source records none (CommonRoad, WOMD
    /// JSON without `sdc_track_index`): see `data::import`'s ego rule.
    #[arg(long, default_value_t = crate::data::import::DEFAULT_MAX_EGOS as u64, value_parser = clap::value_parser!(u64).range(1..=1000))]
    pub max_egos: u64,
    /// Also write the world scenes as JSON lines here.
    #[arg(long)]
    pub scenes_out: Option<PathBuf>,
    /// A splits file (`data/real-splits.toml`): import only the scenarios it
    /// gives `--role` (and `--source`); inputs it does not name are left out.
    #[arg(long, requires = "role")]
    pub splits: Option<PathBuf>,
    /// With `--splits`: train, calibration, decision or report.
    #[arg(long, requires = "splits", value_parser = clap::builder::PossibleValuesParser::new(import::splits::ROLES))]
    pub role: Option<String>,
    /// With `--splits`: only this source's scenarios (womd, nuscenes, av2, commonroad).
    #[arg(long, requires = "splits")]
    pub source: Option<String>,
}

/// `--format`: `auto` or one of the formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FormatChoice(pub Option<Format>);

fn parse_format(s: &str) -> Result<FormatChoice, String> {
    if s == "auto" {
        Ok(FormatChoice(None))
    } else {
        s.parse().map(|f| FormatChoice(Some(f)))
    }
}

impl ImportArgs {
    /// Imports the inputs.
    pub fn run(&self) -> Result<()> {
        let out = self.out.as_path();
        let mut inputs = import::inputs(&self.input, self.format.0)?;
        if let (Some(file), Some(role)) = (&self.splits, &self.role) {
            let splits = import::splits::Splits::read(file)?;
            let before = inputs.len();
            inputs.retain(|(p, _)| {
                splits
                    .entry_of(p)
                    .is_some_and(|e| e.role == *role && self.source.as_ref().is_none_or(|s| *s == e.source))
            });
            println!(
                "{} of {before} inputs have role {role}{} in {}",
                inputs.len(),
                self.source
                    .as_ref()
                    .map_or(String::new(), |s| format!(" and source {s}")),
                file.display()
            );
            if inputs.is_empty() {
                bail!("no input has role {role} in {}", file.display());
            }
        }
        let source = format!(
            "eomap import {}",
            inputs
                .iter()
                .map(|(p, _)| p.display().to_string())
                .collect::<Vec<_>>()
                .join(" ")
        );
        let mut data = PendingDataset::create(out, 4096, &source, None)?;
        let mut worlds_out = PendingFile::create_optional(self.scenes_out.as_deref())?;
        let options = import::Options {
            max_egos: self.max_egos as usize,
        };
        let start = Instant::now();
        let mut scenarios: Box<dyn Iterator<Item = Result<WorldScene>>> = Box::new(std::iter::empty());
        for (path, format) in &inputs {
            // Opened (and its framing checked) up front where the format allows; read as the import goes.
            let (path, format) = (path.clone(), *format);
            let scenes = import::scenes(&path, format, options)
                .map(|it| it.map(move |s| s.with_context(|| format!("{} ({format})", path.display()))));
            scenarios = Box::new(scenarios.chain(scenes?));
        }
        let stride = self.stride as usize;
        let samples_of = |w: &WorldScene| -> Vec<Sample> {
            import::present_steps(w, stride)
                .filter_map(|t| make_sample(w, t))
                .collect()
        };
        let progress = indicatif::ProgressBar::hidden();
        let (count, tally) = stream_samples(scenarios, samples_of, &mut data, worlds_out.as_mut(), &progress)?;
        if tally.samples == 0 {
            bail!("no sample: no scene has 2 s of history and 3 s of future for its ego");
        }
        data.persist()?;
        persist_all([worlds_out])?;
        let (lo, hi) = tally.drawn.unwrap_or_default();
        let (unseen_on, vehicles_on) = tally.on_drivable();
        println!(
            "{} inputs, {count} scenes, {} samples, {:.1}% with unseen vehicles, {lo}..{hi} agents drawn per sample, in {:.1} s; written to {}",
            inputs.len(),
            tally.samples,
            tally.unseen_share(),
            start.elapsed().as_secs_f64(),
            out.display()
        );
        println!(
            "on the drawn drivable area: {unseen_on:.1}% of the unseen vehicles' cells, {vehicles_on:.1}% of the present vehicles' cells"
        );
        Ok(())
    }
}

/// `eomap import-womd`: `eomap import --format womd-tfrecord`, kept for the
/// scripts that call it.
#[derive(Args, Clone, Debug)]
pub struct ImportWomdArgs {
    /// TFRecord files.
    #[arg(long, num_args = 1.., required = true)]
    pub input: Vec<PathBuf>,
    /// Output directory for the shards.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the world scenes as JSON lines here.
    #[arg(long)]
    pub scenes_out: Option<PathBuf>,
}

impl ImportWomdArgs {
    /// Imports the scenarios.
    pub fn run(&self) -> Result<()> {
        ImportArgs {
            input: self.input.clone(),
            out: self.out.clone(),
            format: FormatChoice(Some(Format::WomdTfrecord)),
            stride: 1,
            max_egos: crate::data::import::DEFAULT_MAX_EGOS as u64,
            scenes_out: self.scenes_out.clone(),
            splits: None,
            role: None,
            source: None,
        }
        .run()
    }
}

/// `eomap samples`: world scenes from a JSON-lines file to shards, streamed.
#[derive(Args, Clone, Debug)]
pub struct SamplesArgs {
    /// JSON-lines scene file.
    #[arg(long)]
    pub input: PathBuf,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
}

impl SamplesArgs {
    /// Turns the scenes into a data set.
    pub fn run(&self) -> Result<()> {
        let (input, out) = (self.input.as_path(), self.out.as_path());
        let mut data = PendingDataset::create(out, 4096, &input.display().to_string(), None)?;
        let samples_of = |w: &WorldScene| -> Vec<Sample> {
            (eomap::geometry::HISTORY_STEPS..w.steps())
                .filter_map(|t| make_sample(w, t))
                .collect()
        };
        let progress = indicatif::ProgressBar::hidden();
        let (_, tally) = stream_samples(
            crate::data::world::scenes(input)?,
            samples_of,
            &mut data,
            None,
            &progress,
        )?;
        if tally.samples == 0 {
            bail!(
                "{}: no scene has 2 s of history and 3 s of future for its ego",
                input.display()
            );
        }
        data.persist()?;
        println!(
            "{} samples, {:.1}% with unseen vehicles, written to {}",
            tally.samples,
            tally.unseen_share(),
            out.display()
        );
        Ok(())
    }
}
