//! The `eomap` subcommands.

use crate::eval::baselines::{self, Baseline};
use crate::eval::metrics::{Metrics, Row};
use crate::render::sample_picture;
use crate::data::sample::{make_sample, Sample};
use crate::data::shard::{self, Shard};
use crate::data::sim::{sample_times, simulate_scene};
use crate::data::world::{self, WorldScene};
use anyhow::{bail, Context, Result};
use eomap::channel;
use eomap::geometry::{CELLS, GRID};
use indicatif::ParallelProgressIterator;
use rayon::prelude::*;
use safetensors::tensor::{Dtype, TensorView};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// Scenes processed together: enough for both cores, few enough that memory
/// stays flat (a sample is 45 KB; a simulated scene makes about 50).
const SCENES_PER_BATCH: usize = 64;

/// Running figures of a data command, for its closing line.
#[derive(Default)]
struct DataTally {
    samples: usize,
    with_unseen: usize,
    drawn: Option<(usize, usize)>,
}

impl DataTally {
    fn add(&mut self, sample: &Sample) {
        self.samples += 1;
        self.with_unseen += usize::from(sample.unseen.iter().any(|&u| u != 0));
        let (lo, hi) = self.drawn.unwrap_or((usize::MAX, 0));
        self.drawn = Some((lo.min(sample.drawn_agents), hi.max(sample.drawn_agents)));
    }

    fn unseen_share(&self) -> f64 {
        100.0 * self.with_unseen as f64 / self.samples.max(1) as f64
    }
}

/// Streams the samples of `scenes` (made in parallel, `SCENES_PER_BATCH` at a
/// time, kept in order) into `data`, and each scene into `scenes_out` if
/// given. `samples_of` turns a scene into its samples.
fn stream_samples(
    scenes: impl Iterator<Item = Result<WorldScene>>,
    samples_of: impl Fn(&WorldScene) -> Vec<Sample> + Sync,
    data: &mut crate::io::PendingDataset,
    mut scenes_out: Option<&mut crate::io::PendingFile>,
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

/// `eomap simulate`: scenes are simulated and written shard by shard, so
/// memory stays flat in `scenes`; the outputs appear together at the end.
pub fn simulate(scenes: u64, seed: u64, out: &Path, scenes_out: Option<&Path>, shard_size: usize) -> Result<()> {
    if scenes == 0 {
        bail!("--scenes must be at least 1");
    }
    let source = format!("eomap simulate --scenes {scenes} --seed {seed}");
    let mut data = crate::io::PendingDataset::create(out, shard_size, &source, Some(seed))?;
    let mut worlds_out = crate::io::PendingFile::create_optional(scenes_out)?;
    let start = Instant::now();
    let worlds = (0..scenes).map(|i| Ok(simulate_scene(seed, i)));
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
    crate::io::persist_all([worlds_out])?;
    println!(
        "{} samples from {scenes} scenes in {elapsed:.1} s ({:.0} samples/s); {:.1}% with unseen vehicles; written to {}",
        tally.samples,
        tally.samples as f64 / elapsed,
        tally.unseen_share(),
        out.display()
    );
    Ok(())
}

/// `eomap import-womd`: scenario by scenario (memory: a batch of scenarios
/// and one shard), the outputs appearing together at the end.
pub fn import_womd(inputs: &[std::path::PathBuf], out: &Path, scenes_out: Option<&Path>) -> Result<()> {
    let source = format!(
        "eomap import-womd {}",
        inputs
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" ")
    );
    let mut data = crate::io::PendingDataset::create(out, 4096, &source, None)?;
    let mut worlds_out = crate::io::PendingFile::create_optional(scenes_out)?;
    let mut scenarios: Box<dyn Iterator<Item = Result<WorldScene>>> = Box::new(std::iter::empty());
    for path in inputs {
        // Opened (and its emptiness checked) up front; read as the import goes.
        scenarios = Box::new(scenarios.chain(crate::data::womd::scenarios(path)?));
    }
    let samples_of = |w: &WorldScene| -> Vec<Sample> {
        crate::data::womd::present_steps(w)
            .filter_map(|t| make_sample(w, t))
            .collect()
    };
    let progress = indicatif::ProgressBar::hidden();
    let (count, tally) = stream_samples(scenarios, samples_of, &mut data, worlds_out.as_mut(), &progress)?;
    if tally.samples == 0 {
        bail!("no sample: no scenario has 2 s of history and 3 s of future for its self-driving car");
    }
    data.persist()?;
    crate::io::persist_all([worlds_out])?;
    let (lo, hi) = tally.drawn.unwrap_or_default();
    println!(
        "{count} scenarios, {} samples, {:.1}% with unseen vehicles, {lo}..{hi} agents drawn per sample; written to {}",
        tally.samples,
        tally.unseen_share(),
        out.display()
    );
    Ok(())
}

/// `eomap samples`: world scenes from a JSON-lines file to shards, streamed.
pub fn samples_from_scenes(input: &Path, out: &Path) -> Result<()> {
    let mut data = crate::io::PendingDataset::create(out, 4096, &input.display().to_string(), None)?;
    let samples_of = |w: &WorldScene| -> Vec<Sample> {
        (eomap::geometry::HISTORY_STEPS..w.steps())
            .filter_map(|t| make_sample(w, t))
            .collect()
    };
    let progress = indicatif::ProgressBar::hidden();
    let (_, tally) = stream_samples(world::scenes(input)?, samples_of, &mut data, None, &progress)?;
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

/// A predictor `eval` can run on every sample.
pub trait Method: Sync {
    /// Name in tables, JSON and dumps.
    fn name(&self) -> &str;
    /// The EOM (U5F3 bits) for sample `i`.
    fn predict(&self, data: &Shard, i: usize) -> Result<Vec<u8>>;
}

/// A physics baseline as a [`Method`].
pub struct BaselineMethod(pub Baseline);

/// The input's drivable mask of sample `i`.
pub fn drivable(data: &Shard, i: usize) -> Vec<bool> {
    data.input(i)[channel::DRIVABLE * CELLS..(channel::DRIVABLE + 1) * CELLS]
        .iter()
        .map(|&v| v > 0)
        .collect()
}

impl Method for BaselineMethod {
    fn name(&self) -> &str {
        baselines::name(self.0)
    }
    fn predict(&self, data: &Shard, i: usize) -> Result<Vec<u8>> {
        Ok(baselines::predict(self.0, &data.agents(i), &drivable(data, i)))
    }
}

/// The float model as a [`Method`] (candle on the CPU, one sample at a time;
/// candle parallelises inside each convolution).
pub struct FloatMethod(crate::float::model::FloatModel);

impl FloatMethod {
    /// Loads weights, refusing missing or misshapen tensors.
    pub fn load(path: &Path) -> Result<Self> {
        Ok(Self(crate::float::model::FloatModel::load(path, &candle_core::Device::Cpu)?))
    }
}

impl Method for FloatMethod {
    fn name(&self) -> &str {
        "float"
    }
    fn predict(&self, data: &Shard, i: usize) -> Result<Vec<u8>> {
        let x = crate::float::model::input_tensor(&[data.input(i)], &candle_core::Device::Cpu)?;
        let out = self.0.forward(&x, false)?;
        Ok(crate::float::model::to_bits(&out.steps)?.remove(0))
    }
}

/// Largest blob file read: a blob for this architecture is 131 KiB and must
/// fit the Cortex-M7's flash; a file past this bound is refused unread.
pub const MAX_BLOB_BYTES: u64 = 1 << 20;

/// The bytes of a blob file, refused before reading if larger than any blob.
pub fn read_blob(path: &Path) -> Result<Vec<u8>> {
    crate::io::read_bounded(path, MAX_BLOB_BYTES, "blob")
}

/// The int8 kernel (the no_std crate itself) as a [`Method`].
pub struct Int8Method {
    weights: eomap::Weights<'static>,
}

impl Int8Method {
    /// Reads and checks a blob.
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_bytes(read_blob(path)?).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }

    /// From blob bytes already in memory. The bytes are kept for the rest of
    /// the process (a command loads a blob or two), so the blob is parsed
    /// and checked once, not once per sample.
    pub fn from_bytes(blob: Vec<u8>) -> Result<Self> {
        let blob: &'static [u8] = Box::leak(blob.into_boxed_slice());
        let weights = eomap::Weights::parse(blob).map_err(|e| anyhow::anyhow!("blob: {e}"))?;
        Ok(Self { weights })
    }
}

thread_local! {
    /// One kernel workspace per evaluation thread, reused for every sample.
    static WORKSPACE: std::cell::RefCell<Box<eomap::Workspace>> = std::cell::RefCell::new(Box::default());
}

impl Method for Int8Method {
    fn name(&self) -> &str {
        "int8"
    }
    fn predict(&self, data: &Shard, i: usize) -> Result<Vec<u8>> {
        let model = eomap::Model::new(self.weights);
        let raster = eomap::Raster::from_slice(data.input(i)).context("raster size")?;
        let mut eom = eomap::Eom::free();
        WORKSPACE
            .with_borrow_mut(|ws| model.predict(&raster, ws, &mut eom))
            .map_err(|e| anyhow::anyhow!("inference: {e}"))?;
        Ok(eom.bits().collect())
    }
}

/// Metrics of every method over the data, and (if asked) every prediction.
pub fn evaluate(data: &Shard, methods: &[&dyn Method], keep: bool) -> Result<(Vec<Metrics>, Vec<Vec<u8>>)> {
    let n = data.len();
    let per_sample: Vec<Vec<Vec<u8>>> = (0..n)
        .into_par_iter()
        .progress_with(crate::progress(n as u64, "evaluate"))
        .map(|i| methods.iter().map(|m| m.predict(data, i)).collect::<Result<Vec<_>>>())
        .collect::<Result<_>>()?;
    let mut metrics = vec![Metrics::default(); methods.len()];
    let mut kept = vec![Vec::new(); if keep { methods.len() } else { 0 }];
    for (i, preds) in per_sample.iter().enumerate() {
        let d = drivable(data, i);
        for (k, p) in preds.iter().enumerate() {
            metrics[k].add(p, data.eom(i), data.unseen(i), &d);
            if keep {
                kept[k].extend_from_slice(p);
            }
        }
    }
    Ok((metrics, kept))
}

/// The table in the paper's layout.
pub fn format_table(names: &[&str], rows: &[Row]) -> String {
    let mut s = format!(
        "{:<8} {:>7} {:>9} {:>7} {:>7} {:>7} {:>8} {:>9}\n",
        "method", "MR %", "MR drv %", "Aggr", "UR0.3", "UR0.5", "UR0.7", "MSE"
    );
    for (n, r) in names.iter().zip(rows) {
        s += &format!(
            "{:<8} {:>7.2} {:>9.2} {:>7.2} {:>7.1} {:>7.1} {:>8.1} {:>9.2}\n",
            n.to_uppercase(),
            r.mr,
            r.mr_drivable,
            r.aggressiveness,
            r.ur_03,
            r.ur_05,
            r.ur_07,
            r.mse
        );
    }
    s
}

#[derive(Serialize)]
struct EvalJson<'a> {
    n_samples: u64,
    n_unseen_samples: u64,
    models: BTreeMap<&'a str, Row>,
}

/// What `eomap eval` (and `check` and `demo`) run and write.
#[derive(Clone, Debug, Default)]
pub struct EvalOptions<'a> {
    /// Run the four physics baselines.
    pub baselines: bool,
    /// Float weights to run.
    pub float: Option<&'a Path>,
    /// int8 blob to run.
    pub int8: Option<&'a Path>,
    /// Where the metrics JSON goes.
    pub json: Option<&'a Path>,
    /// Where the predictions dump goes.
    pub dump: Option<&'a Path>,
    /// With both models: the agreement to require.
    pub tolerances: Option<Tolerances>,
}

/// `eomap eval`: every method once over the data, the table, the JSON and
/// dump files, and with float and int8 both present the agreement between
/// them. Returns `false` when a requested tolerance is exceeded.
pub fn eval(data_dir: &Path, o: &EvalOptions<'_>) -> Result<bool> {
    // Outputs are checked before the work and appear together after it.
    let mut json_out = crate::io::PendingFile::create_optional(o.json)?;
    let mut dump_out = crate::io::PendingFile::create_optional(o.dump)?;
    let data = shard::read_dir(data_dir)?;
    if data.is_empty() {
        bail!("{} holds no sample", data_dir.display());
    }
    let baseline_methods: Vec<BaselineMethod> = if o.baselines {
        baselines::ALL.iter().map(|&b| BaselineMethod(b)).collect()
    } else {
        vec![]
    };
    let float_method = o.float.map(FloatMethod::load).transpose()?;
    let int8_method = o.int8.map(Int8Method::load).transpose()?;
    let mut methods: Vec<&dyn Method> = baseline_methods.iter().map(|m| m as &dyn Method).collect();
    if let Some(m) = &float_method {
        methods.push(m);
    }
    if let Some(m) = &int8_method {
        methods.push(m);
    }
    if methods.is_empty() {
        bail!("nothing to evaluate: pass --baselines, --float or --int8");
    }
    let both = float_method.is_some() && int8_method.is_some();
    let (metrics, preds) = evaluate(&data, &methods, o.dump.is_some() || both)?;
    let names: Vec<&str> = methods.iter().map(|m| m.name()).collect();
    let rows: Vec<Row> = metrics.iter().map(Metrics::row).collect();
    println!(
        "{} samples, {} with unseen vehicles ({})",
        metrics[0].samples(),
        metrics[0].unseen_samples(),
        data_dir.display()
    );
    print!("{}", format_table(&names, &rows));
    if let Some(file) = json_out.as_mut() {
        let out = EvalJson {
            n_samples: metrics[0].samples(),
            n_unseen_samples: metrics[0].unseen_samples(),
            models: names.iter().copied().zip(rows.iter().copied()).collect(),
        };
        file.set(serde_json::to_string_pretty(&out)?.as_bytes())?;
    }
    if let Some(file) = dump_out.as_mut() {
        let shape = vec![data.len(), GRID, GRID];
        let mut tensors = vec![
            ("eom".to_string(), TensorView::new(Dtype::U8, shape.clone(), &data.eom)?),
            (
                "unseen".to_string(),
                TensorView::new(Dtype::U8, shape.clone(), &data.unseen)?,
            ),
        ];
        for (name, p) in names.iter().zip(&preds) {
            tensors.push((format!("pred.{name}"), TensorView::new(Dtype::U8, shape.clone(), p)?));
        }
        file.set(&safetensors::serialize(tensors, None)?)?;
    }
    crate::io::persist_all([json_out, dump_out])?;
    if !both {
        return Ok(true);
    }
    let (f, q) = (names.len() - 2, names.len() - 1);
    Ok(agreement(
        &data,
        (&rows[f], &preds[f]),
        (&rows[q], &preds[q]),
        o.tolerances,
    ))
}

/// Prints how int8 differs from float; `false` when outside `tol`.
fn agreement(data: &Shard, float: (&Row, &[u8]), int8: (&Row, &[u8]), tol: Option<Tolerances>) -> bool {
    let (a, b) = (float.0, int8.0);
    let d = [b.mr - a.mr, b.ur_03 - a.ur_03, b.ur_05 - a.ur_05, b.ur_07 - a.ur_07];
    println!(
        "int8 - float: MR {:+.3} points, UR0.3 {:+.2}, UR0.5 {:+.2}, UR0.7 {:+.2}, aggressiveness {:+.3}",
        d[0],
        d[1],
        d[2],
        d[3],
        b.aggressiveness - a.aggressiveness
    );
    let mut worst: Vec<(usize, usize)> = (0..data.len())
        .map(|i| {
            let cells = i * CELLS..(i + 1) * CELLS;
            let later = float.1[cells.clone()]
                .iter()
                .zip(&int8.1[cells])
                .filter(|(x, y)| y > x)
                .count();
            (later, i)
        })
        .collect();
    let later_cells: usize = worst.iter().map(|w| w.0).sum();
    let later_pct = 100.0 * later_cells as f64 / (data.len() * CELLS) as f64;
    println!("int8 later than float on {later_pct:.3}% of cells");
    worst.sort_by(|x, y| y.cmp(x));
    println!("worst samples (cells where int8 is later than float):");
    for (n, i) in worst.iter().take(5) {
        println!("  {n:>5}  {}", data.ids[*i]);
    }
    let Some(tol) = tol else { return true };
    let ok = d[0].abs() <= tol.max_dmr && d[1..].iter().all(|x| x.abs() <= tol.max_dur) && later_pct <= tol.max_later;
    println!(
        "{}: |dMR| <= {} points, |dUR| <= {} points, int8 later on <= {}% of cells",
        if ok { "PASS" } else { "FAIL" },
        tol.max_dmr,
        tol.max_dur,
        tol.max_later
    );
    ok
}

/// `eomap render`.
pub fn render(data_dir: &Path, out: &Path, limit: usize, dump: Option<&Path>) -> Result<()> {
    crate::io::check_output_dir(out)?;
    let data = shard::read_dir(data_dir)?;
    let dumped = match dump {
        Some(path) => {
            let bytes = crate::io::read_bounded(path, shard::MAX_SHARD_BYTES, "dump")?;
            let t = safetensors::SafeTensors::deserialize(&bytes)
                .with_context(|| format!("{} is not a dump", path.display()))?;
            let mut preds = Vec::new();
            for (name, view) in t.tensors() {
                if let Some(method) = name.strip_prefix("pred.") {
                    if view.shape() != [data.len(), GRID, GRID] {
                        bail!(
                            "{}: `{name}` has shape {:?}, not that of {}",
                            path.display(),
                            view.shape(),
                            data_dir.display()
                        );
                    }
                    preds.push((method.to_string(), view.data().to_vec()));
                }
            }
            preds.sort();
            Some(preds)
        }
        None => None,
    };
    // Samples with unseen vehicles first: they are the point of the pictures.
    let mut order: Vec<usize> = (0..data.len()).collect();
    order.sort_by_key(|&i| !data.unseen(i).iter().any(|&u| u != 0));
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    // The pictures appear together, once all are drawn.
    let mut pictures = Vec::new();
    for &i in order.iter().take(limit) {
        let predictions: Vec<(&str, Vec<u8>)> = match &dumped {
            Some(preds) => preds
                .iter()
                .map(|(n, p)| (n.as_str(), p[i * CELLS..(i + 1) * CELLS].to_vec()))
                .collect(),
            None => baselines::ALL
                .iter()
                .map(|&b| {
                    (
                        baselines::name(b),
                        baselines::predict(b, &data.agents(i), &drivable(&data, i)),
                    )
                })
                .collect(),
        };
        let img = sample_picture(data.input(i), data.eom(i), data.unseen(i), &predictions);
        let name = data.ids[i].replace(['@', '/'], "_");
        let mut file = crate::io::PendingFile::create(&out.join(format!("{i:05}-{name}.png")))?;
        file.fill(|w| img.write_png(w))?;
        pictures.push(Some(file));
    }
    crate::io::persist_all(pictures)?;
    println!("{} pictures in {}", limit.min(data.len()), out.display());
    Ok(())
}

/// `eomap quantize`.
pub fn quantize(weights: &Path, calib: &Path, out: &Path, max_later_percent: f64, limit: usize) -> Result<()> {
    let mut pending = crate::io::PendingFile::create(out)?;
    let model = crate::float::model::FloatModel::load(weights, &candle_core::Device::Cpu)?;
    crate::quantize::ensure_whole_network(&model).with_context(|| format!("quantizing {}", weights.display()))?;
    let data = shard::read_dir(calib)?;
    if data.is_empty() {
        bail!("the calibration set {} is empty", calib.display());
    }
    if !(0.0..=100.0).contains(&max_later_percent) {
        bail!("--max-later must be a share in 0..=100 %, not {max_later_percent}");
    }
    let q = crate::quantize::quantize(&model, &data, limit, max_later_percent)?;
    pending.set(&q.blob)?;
    pending.persist()?;
    println!(
        "activation ranges tried on {} calibration samples:",
        data.len().min(limit)
    );
    println!(
        "{:<12} {:<16} {:>14} {:>16}",
        "ranges", "bias correction", "int8 later %", "mean |diff| st"
    );
    for t in &q.tried {
        let kept = if *t == q.kept { "  <- kept" } else { "" };
        let corrected = if t.bias_corrected { "yes" } else { "no" };
        println!(
            "{:<12} {:<16} {:>14.3} {:>16.4}{kept}",
            format!("{:?}", t.method),
            corrected,
            t.later,
            t.mean_diff
        );
    }
    let c = &q.offset_cost;
    println!(
        "head table lowered by {}/8 steps: int8 later than float on {:.3}% of calibration cells (target {max_later_percent}%, {:.3}% without)",
        q.head_offset, c.later.1, c.later.0
    );
    println!(
        "{:<14} {:>7} {:>7} {:>7} {:>7} {:>7}",
        "calibration", "MR %", "Aggr", "UR0.3", "UR0.5", "UR0.7"
    );
    for (name, r) in [("float", c.float), ("int8, no offset", c.plain), ("int8", c.offset)] {
        println!(
            "{name:<14} {:>7.3} {:>7.3} {:>7.1} {:>7.1} {:>7.1}",
            r.mr, r.aggressiveness, r.ur_03, r.ur_05, r.ur_07
        );
    }
    println!(
        "the offset costs {:+.3} aggressiveness and moves MR by {:+.3} points",
        c.offset.aggressiveness - c.plain.aggressiveness,
        c.offset.mr - c.plain.mr
    );
    println!("{:<8} {:>12} {:>6} {:>10}", "layer", "scale", "zp", "SQNR dB");
    for l in &q.layers {
        let (scale, zp) = l.output.map_or((String::from("-"), String::from("-")), |p| {
            (format!("{:.6}", p.scale), p.zero_point.to_string())
        });
        let sqnr = l.sqnr_db.map_or(String::from("-"), |v| format!("{v:.1}"));
        println!("{:<8} {:>12} {:>6} {:>10}", l.name, scale, zp, sqnr);
    }
    println!("wrote {} ({} bytes)", out.display(), q.blob.len());
    Ok(())
}

/// Tolerances of `eomap check`.
#[derive(Clone, Copy, Debug)]
pub struct Tolerances {
    /// Largest |MR(int8) - MR(float)|, percentage points.
    pub max_dmr: f64,
    /// Largest |UR_α(int8) - UR_α(float)|, points, for each α.
    pub max_dur: f64,
    /// Largest share of cells where int8 is later than float, %.
    pub max_later: f64,
}

/// The blob tools use when none is named: the bundled one.
pub fn default_blob() -> (Vec<u8>, String) {
    (
        eomap::BUNDLED_BLOB.to_vec(),
        "the bundled blob (weights/eomap-int8.bin)".to_string(),
    )
}

/// Where the shipped weights live.
pub fn weights_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights")
}

/// `eomap demo`: a fresh synthetic validation set, the baselines, the float
/// model and the bundled int8 kernel, the agreement, and pictures.
pub fn demo(out: &Path, scenes: u64, seed: u64) -> Result<()> {
    let float = weights_dir().join("eomap-f32.safetensors");
    let int8 = weights_dir().join("eomap-int8.bin");
    for p in [&float, &int8] {
        if !p.exists() {
            bail!("{} is missing: the demo needs the shipped weights", p.display());
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let data = out.join("data");
    println!("== 1. simulate {scenes} fresh scenes (seed {seed})");
    simulate(scenes, seed, &data, None, 4096)?;
    println!("\n== 2. metrics of the physics baselines, the float model and the int8 kernel, and their agreement");
    let dump = out.join("predictions.safetensors");
    let ok = eval(
        &data,
        &EvalOptions {
            baselines: true,
            float: Some(&float),
            int8: Some(&int8),
            json: Some(&out.join("metrics.json")),
            dump: Some(&dump),
            tolerances: Some(Tolerances {
                max_dmr: 0.1,
                max_dur: 1.0,
                max_later: 0.5,
            }),
        },
    )?;
    println!("\n== 3. pictures");
    render(&data, &out.join("pictures"), 8, Some(&dump))?;
    println!(
        "\ndemo written to {} (metrics.json, predictions.safetensors, pictures/)",
        out.display()
    );
    if !ok {
        println!("note: outside at least one tolerance of `eomap check` on this set (see above and weights/MODEL.md)");
    }
    Ok(())
}

/// `eomap upgrade-blob`: a version-1 blob rewritten in the current format
/// (weights reordered, nothing requantized), checked by the parser before it is written.
pub fn upgrade_blob(input: &Path, out: &Path) -> Result<()> {
    let mut pending = crate::io::PendingFile::create(out)?;
    let old = read_blob(input)?;
    let new = eomap::blob::upgrade_v1(&old).map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))?;
    eomap::Weights::parse(&new)
        .map_err(|e| anyhow::anyhow!("{}: the upgraded blob is refused: {e}", input.display()))?;
    pending.set(&new)?;
    pending.persist()?;
    println!(
        "{} (version 1) -> {} (version {})",
        input.display(),
        out.display(),
        eomap::blob::VERSION
    );
    Ok(())
}
