//! The `eomap` subcommands.

use crate::baselines::{self, Baseline};
use crate::metrics::{Metrics, Row};
use crate::render::sample_picture;
use crate::sample::{make_sample, Sample};
use crate::shard::{self, Shard};
use crate::sim::{sample_times, simulate_scene};
use crate::world::{self, WorldScene};
use anyhow::{bail, Context, Result};
use eomap::geometry::{CELLS, GRID};
use eomap::raster::channel;
use indicatif::ParallelProgressIterator;
use rayon::prelude::*;
use safetensors::tensor::{Dtype, TensorView};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// Writes a data set directory whole: shards go to a temporary directory
/// beside `out`, which then replaces `out`. An existing `out` is replaced only
/// if it holds nothing but shards, so no other file is ever lost.
pub fn write_dataset(out: &Path, shards: &[Shard]) -> Result<()> {
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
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
    let tmp = tempfile::Builder::new().prefix(".eomap-data-").tempdir_in(parent)?;
    for (i, s) in shards.iter().enumerate() {
        s.write(&tmp.path().join(format!("shard-{i:05}.safetensors")))?;
    }
    if out.exists() {
        std::fs::remove_dir_all(out).with_context(|| format!("cannot replace {}", out.display()))?;
    }
    let tmp = tmp.keep();
    std::fs::rename(&tmp, out).with_context(|| format!("cannot move the data set into {}", out.display()))?;
    Ok(())
}

fn shards_of(samples: &[Sample], shard_size: usize, source: &str, seed: Option<u64>) -> Vec<Shard> {
    samples
        .chunks(shard_size.max(1))
        .map(|c| Shard::from_samples(c, source, seed))
        .collect()
}

fn unseen_share(samples: &[Sample]) -> f64 {
    let n = samples.iter().filter(|s| s.unseen.iter().any(|&u| u != 0)).count();
    100.0 * n as f64 / samples.len().max(1) as f64
}

/// `eomap simulate`.
pub fn simulate(scenes: u64, seed: u64, out: &Path, scenes_out: Option<&Path>, shard_size: usize) -> Result<()> {
    if scenes == 0 {
        bail!("--scenes must be at least 1");
    }
    let start = Instant::now();
    let results: Vec<(Option<WorldScene>, Vec<Sample>)> = (0..scenes)
        .into_par_iter()
        .progress_with(crate::progress(scenes, "simulate"))
        .map(|i| {
            let world = simulate_scene(seed, i);
            let samples: Vec<Sample> = sample_times(&world)
                .into_iter()
                .filter_map(|t| make_sample(&world, t))
                .collect();
            (scenes_out.map(|_| world), samples)
        })
        .collect();
    let samples: Vec<Sample> = results.iter().flat_map(|(_, s)| s.iter().cloned()).collect();
    if samples.is_empty() {
        bail!("the simulation produced no sample");
    }
    let elapsed = start.elapsed().as_secs_f64();
    let source = format!("eomap simulate --scenes {scenes} --seed {seed}");
    write_dataset(out, &shards_of(&samples, shard_size, &source, Some(seed)))?;
    if let Some(path) = scenes_out {
        let worlds: Vec<WorldScene> = results.into_iter().filter_map(|(w, _)| w).collect();
        world::write_scenes(path, &worlds)?;
    }
    println!(
        "{} samples from {scenes} scenes in {elapsed:.1} s ({:.0} samples/s); {:.1}% with unseen vehicles; written to {}",
        samples.len(),
        samples.len() as f64 / elapsed,
        unseen_share(&samples),
        out.display()
    );
    Ok(())
}

/// `eomap import-womd`.
pub fn import_womd(inputs: &[std::path::PathBuf], out: &Path, scenes_out: Option<&Path>) -> Result<()> {
    let mut worlds = Vec::new();
    for path in inputs {
        worlds.extend(crate::womd::read_file(path)?);
    }
    let samples: Vec<Sample> = worlds
        .par_iter()
        .flat_map_iter(|w| {
            crate::womd::present_steps(w)
                .filter_map(|t| make_sample(w, t))
                .collect::<Vec<_>>()
        })
        .collect();
    if samples.is_empty() {
        bail!("no sample: no scenario has 2 s of history and 3 s of future for its self-driving car");
    }
    let source = format!(
        "eomap import-womd {}",
        inputs
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" ")
    );
    write_dataset(out, &shards_of(&samples, 4096, &source, None))?;
    if let Some(path) = scenes_out {
        world::write_scenes(path, &worlds)?;
    }
    let drawn: Vec<usize> = samples.iter().map(|s| s.drawn_agents).collect();
    println!(
        "{} scenarios, {} samples, {:.1}% with unseen vehicles, {}..{} agents drawn per sample; written to {}",
        worlds.len(),
        samples.len(),
        unseen_share(&samples),
        drawn.iter().min().unwrap_or(&0),
        drawn.iter().max().unwrap_or(&0),
        out.display()
    );
    Ok(())
}

/// `eomap samples`: world scenes from a JSON-lines file to shards.
pub fn samples_from_scenes(input: &Path, out: &Path) -> Result<()> {
    let worlds = world::read_scenes(input)?;
    let samples: Vec<Sample> = worlds
        .par_iter()
        .flat_map_iter(|w| {
            let times: Vec<usize> = (eomap::geometry::HISTORY_STEPS..w.steps()).collect();
            times.into_iter().filter_map(|t| make_sample(w, t)).collect::<Vec<_>>()
        })
        .collect();
    if samples.is_empty() {
        bail!(
            "{}: no scene has 2 s of history and 3 s of future for its ego",
            input.display()
        );
    }
    write_dataset(out, &shards_of(&samples, 4096, &input.display().to_string(), None))?;
    println!(
        "{} samples, {:.1}% with unseen vehicles, written to {}",
        samples.len(),
        unseen_share(&samples),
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
pub struct FloatMethod(crate::model::FloatModel);

impl FloatMethod {
    /// Loads weights, refusing missing or misshapen tensors.
    pub fn load(path: &Path) -> Result<Self> {
        Ok(Self(crate::model::FloatModel::load(path, &candle_core::Device::Cpu)?))
    }
}

impl Method for FloatMethod {
    fn name(&self) -> &str {
        "float"
    }
    fn predict(&self, data: &Shard, i: usize) -> Result<Vec<u8>> {
        let x = crate::model::input_tensor(&[data.input(i)], &candle_core::Device::Cpu)?;
        let out = self.0.forward(&x, false)?;
        Ok(crate::model::to_bits(&out.steps)?.remove(0))
    }
}

/// The int8 kernel (the no_std crate itself) as a [`Method`].
pub struct Int8Method {
    weights: eomap::Weights<'static>,
}

impl Int8Method {
    /// Reads and checks a blob.
    pub fn load(path: &Path) -> Result<Self> {
        let blob = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        Self::from_bytes(blob).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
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
    if let Some(path) = o.json {
        let out = EvalJson {
            n_samples: metrics[0].samples(),
            n_unseen_samples: metrics[0].unseen_samples(),
            models: names.iter().copied().zip(rows.iter().copied()).collect(),
        };
        crate::io::write_bytes(path, serde_json::to_string_pretty(&out)?.as_bytes())?;
    }
    if let Some(path) = o.dump {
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
        crate::io::write_bytes(path, &safetensors::serialize(tensors, None)?)?;
    }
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
    let data = shard::read_dir(data_dir)?;
    let dumped = match dump {
        Some(path) => {
            let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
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
        img.save(&out.join(format!("{i:05}-{name}.png")))?;
    }
    println!("{} pictures in {}", limit.min(data.len()), out.display());
    Ok(())
}

/// `eomap quantize`.
pub fn quantize(weights: &Path, calib: &Path, out: &Path, max_later_percent: f64, limit: usize) -> Result<()> {
    let model = crate::model::FloatModel::load(weights, &candle_core::Device::Cpu)?;
    crate::quantize::ensure_whole_network(&model).with_context(|| format!("quantizing {}", weights.display()))?;
    let data = shard::read_dir(calib)?;
    if data.is_empty() {
        bail!("the calibration set {} is empty", calib.display());
    }
    if !(0.0..=100.0).contains(&max_later_percent) {
        bail!("--max-later must be a share in 0..=100 %, not {max_later_percent}");
    }
    let q = crate::quantize::quantize(&model, &data, limit, max_later_percent)?;
    crate::io::write_bytes(out, &q.blob)?;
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
    let old = std::fs::read(input).with_context(|| format!("cannot read {}", input.display()))?;
    let new = eomap::blob::upgrade_v1(&old).map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))?;
    eomap::Weights::parse(&new)
        .map_err(|e| anyhow::anyhow!("{}: the upgraded blob is refused: {e}", input.display()))?;
    crate::io::write_bytes(out, &new)?;
    println!(
        "{} (version 1) -> {} (version {})",
        input.display(),
        out.display(),
        eomap::blob::VERSION
    );
    Ok(())
}
