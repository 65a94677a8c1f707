//! `eomap eval`, `check` and `render`: methods over a data set, int8
//! against float, pictures.

use crate::data::shard;
use crate::eval::agreement::{report, ToleranceFlags};
use crate::eval::baselines;
use crate::eval::inflow::{self, InflowMethod};
use crate::eval::methods::{BaselineMethod, Int8};
use crate::eval::metrics::{Metrics, Row};
use crate::eval::table::format_table;
use crate::eval::{evaluate, Method};
use crate::float::FloatMethod;
use crate::io::{persist_all, PendingFile};
use crate::render::sample_picture;
use anyhow::{bail, Context, Result};
use clap::Args;
use eomap::geometry::{CELLS, GRID};
use safetensors::tensor::{Dtype, TensorView};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// `eomap eval`: the metrics table of the physics baselines and models on a data set.
#[derive(Args, Clone, Debug)]
pub struct EvalArgs {
    /// Data directory (or one shard).
    #[arg(long)]
    pub data: PathBuf,
    /// Evaluate the four physics baselines and the lane-inflow rule `ci`.
    #[arg(long)]
    pub baselines: bool,
    /// Entry speed of the `ci` rule, m/s (default: calibrated, `eval::inflow::DEFAULT_V_IN`).
    #[arg(long, value_parser = v_in)]
    pub v_in: Option<f32>,
    /// Evaluate these float weights (safetensors).
    #[arg(long)]
    pub float: Option<PathBuf>,
    /// Evaluate this int8 blob with the no_std kernel.
    #[arg(long)]
    pub int8: Option<PathBuf>,
    /// Write the metrics as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write truth and predictions as a safetensors dump here.
    #[arg(long)]
    pub dump: Option<PathBuf>,
}

impl EvalArgs {
    /// Evaluates (no tolerance is held).
    pub fn run(&self) -> Result<()> {
        let o = EvalOptions {
            baselines: self.baselines,
            v_in: self.v_in,
            float: self.float.as_deref(),
            int8: self.int8.as_deref(),
            json: self.json.as_deref(),
            dump: self.dump.as_deref(),
            tolerances: None,
        };
        eval(&self.data, &o).map(|_| ())
    }
}

/// `eomap check`: the int8 kernel agrees with the float model; exits 1 outside tolerance.
#[derive(Args, Clone, Debug)]
pub struct CheckArgs {
    /// Data directory.
    #[arg(long)]
    pub data: PathBuf,
    /// Float weights.
    #[arg(long)]
    pub float: PathBuf,
    /// int8 blob.
    #[arg(long)]
    pub int8: PathBuf,
    /// Largest |MR(int8) - MR(float)| in percentage points [default: 0.05].
    #[arg(long, value_parser = crate::flags::share_percent)]
    pub max_dmr: Option<f64>,
    /// Largest |UR(int8) - UR(float)| in points, for every alpha [default: 0.5].
    #[arg(long, value_parser = crate::flags::share_percent)]
    pub max_dur: Option<f64>,
    /// Largest share (%) of decided cells on which int8 is later than float
    /// by more than one code [default: 0.01].
    #[arg(long, value_parser = crate::flags::share_percent)]
    pub max_later: Option<f64>,
    /// The most codes (1/8 steps) any decided cell may be later than float
    /// [default: none for a map head, 8 (one step, issue #38's bar) for a distributional one].
    #[arg(long, value_parser = clap::value_parser!(i64).range(0..=240))]
    pub max_later_codes: Option<i64>,
    /// Least share (%) of decided cells on which |int8 - float| is at most
    /// --max-cell-off codes [default: 99 for a map head, 98 for a distributional one].
    #[arg(long, value_parser = crate::flags::share_percent)]
    pub min_cells_within: Option<f64>,
    /// The codes (1/8 steps) of --min-cells-within [default: 1].
    #[arg(long, value_parser = clap::value_parser!(i64).range(0..=240))]
    pub max_cell_off: Option<i64>,
    /// Also write both models' metrics and the agreement as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

impl CheckArgs {
    /// Whether int8 is within the tolerances of float (a float model and a
    /// blob with different heads are refused: they are different models).
    pub fn run(&self) -> Result<bool> {
        let o = EvalOptions {
            float: Some(&self.float),
            int8: Some(&self.int8),
            json: self.json.as_deref(),
            tolerances: Some(ToleranceFlags {
                max_dmr: self.max_dmr,
                max_dur: self.max_dur,
                max_later: self.max_later,
                max_cell_off: self.max_cell_off,
                min_cells_within: self.min_cells_within,
                max_later_codes: self.max_later_codes,
            }),
            ..Default::default()
        };
        eval(&self.data, &o)
    }
}

fn head_name(head: eomap::arch::HeadKind) -> &'static str {
    match head {
        eomap::arch::HeadKind::Map => "map",
        eomap::arch::HeadKind::Distribution => "distributional",
    }
}

#[derive(Serialize)]
struct EvalJson<'a> {
    n_samples: u64,
    n_unseen_samples: u64,
    models: BTreeMap<&'a str, Row>,
    /// The trivial map's row on the same samples: the UR a map gets by never saying "free".
    trivial: Row,
    /// A distributional float model's cross-entropy on these samples.
    #[serde(skip_serializing_if = "Option::is_none")]
    float_cross_entropy: Option<crate::float::CrossEntropy>,
    /// With both models: how int8 differs from float.
    #[serde(skip_serializing_if = "Option::is_none")]
    agreement: Option<crate::eval::agreement::Summary>,
}

/// An entry speed: finite, 0.5 to 100 m/s.
fn v_in(s: &str) -> Result<f32, String> {
    let v: f32 = s.parse().map_err(|e| format!("not a number: {e}"))?;
    if !v.is_finite() || !(0.5..=100.0).contains(&v) {
        return Err(format!("must be a speed in 0.5..=100 m/s, not {s}"));
    }
    Ok(v)
}

/// What `eomap eval` (and `check` and `demo`) run and write.
#[derive(Clone, Debug, Default)]
pub struct EvalOptions<'a> {
    /// Run the four physics baselines and `ci`.
    pub baselines: bool,
    /// `ci`'s entry speed (`None`: the calibrated default).
    pub v_in: Option<f32>,
    /// Float weights to run.
    pub float: Option<&'a Path>,
    /// int8 blob to run.
    pub int8: Option<&'a Path>,
    /// Where the metrics JSON goes.
    pub json: Option<&'a Path>,
    /// Where the predictions dump goes.
    pub dump: Option<&'a Path>,
    /// With both models: the agreement to require (a float model and a blob
    /// with different heads are then refused), each bar unset the default
    /// for the blob's head.
    pub tolerances: Option<ToleranceFlags>,
}

/// `eomap eval`: every method once over the data, the table, the JSON and
/// dump files, and with float and int8 both present the agreement between
/// them. Returns `false` when a requested tolerance is exceeded.
pub fn eval(data_dir: &Path, o: &EvalOptions<'_>) -> Result<bool> {
    // Outputs are checked before the work and appear together after it.
    let mut json_out = PendingFile::create_optional(o.json)?;
    let mut dump_out = PendingFile::create_optional(o.dump)?;
    let data = shard::read_dir(data_dir)?;
    if data.is_empty() {
        bail!("{} holds no sample", data_dir.display());
    }
    let baseline_methods: Vec<BaselineMethod> = if o.baselines {
        baselines::ALL.iter().map(|&b| BaselineMethod(b)).collect()
    } else {
        vec![]
    };
    let mut float_method = o.float.map(FloatMethod::load).transpose()?;
    let blob = o.int8.map(crate::eval::methods::read_blob).transpose()?;
    let int8_method = match (&blob, o.int8) {
        (Some(bytes), Some(path)) => Some(Int8::parse(bytes).with_context(|| path.display().to_string())?),
        _ => None,
    };
    // A blob's physics floor is a decision rule, not part of the network: the float model gets it too.
    if let Some(floor) = int8_method.as_ref().and_then(Int8::floor) {
        if float_method
            .as_ref()
            .is_some_and(|f| f.head() == eomap::arch::HeadKind::Distribution)
        {
            println!(
                "the blob's physics floor ({}) is applied to the float model's maps too",
                crate::eval::frontier::describe_floor(floor)
            );
            float_method = float_method.map(|f| f.with_floor(Some(floor)));
        }
    }
    // The agreement is held between one model's two forms only.
    let mut tolerances = None;
    if let (Some(flags), Some(float), Some(int8)) = (o.tolerances, &float_method, &int8_method) {
        let (float_head, blob_head) = (float.head(), int8.head());
        if float_head != blob_head {
            bail!(
                "{} has a {} head and {} a {} head: they are different models",
                o.float.map_or(String::new(), |p| p.display().to_string()),
                head_name(float_head),
                o.int8.map_or(String::new(), |p| p.display().to_string()),
                head_name(blob_head)
            );
        }
        tolerances = Some(flags.for_head(blob_head));
    }
    let inflow_method = o.baselines.then(|| InflowMethod {
        v_in: o.v_in.unwrap_or(inflow::DEFAULT_V_IN),
    });
    let mut methods: Vec<&dyn Method> = baseline_methods.iter().map(|m| m as &dyn Method).collect();
    if let Some(m) = &inflow_method {
        methods.push(m);
    }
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
    let trivial = crate::eval::frontier::trivial_row(&data);
    println!(
        "(UR against the trivial map, every decided cell one code below T, on these samples: UR0.3 {:.1}, UR0.5 {:.1}, UR0.7 {:.1})",
        trivial.ur_03, trivial.ur_05, trivial.ur_07
    );
    // `check` holds two forms of one model to each other; the score is for comparing models.
    let float_cross_entropy = match (&float_method, o.tolerances) {
        (Some(float), None) => float.cross_entropy(&data)?,
        _ => None,
    };
    if let Some(ce) = float_cross_entropy {
        println!(
            "float cross-entropy of its distribution of E (over decided cells and bins, nats; lower is better, no trade-off moves it): {:.5}, on unseen vehicles' cells {:.4}",
            ce.all, ce.unseen
        );
    }
    let agreement = both.then(|| {
        let (f, q) = (names.len() - 2, names.len() - 1);
        report(&data, (&rows[f], &preds[f]), (&rows[q], &preds[q]), tolerances)
    });
    if let Some(file) = json_out.as_mut() {
        let out = EvalJson {
            n_samples: metrics[0].samples(),
            n_unseen_samples: metrics[0].unseen_samples(),
            models: names.iter().copied().zip(rows.iter().copied()).collect(),
            trivial,
            float_cross_entropy,
            agreement: agreement.clone(),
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
    persist_all([json_out, dump_out])?;
    Ok(agreement.and_then(|a| a.passed).unwrap_or(true))
}

/// `eomap render`: PNG pictures of samples: input, truth, predictions, unseen vehicles.
#[derive(Args, Clone, Debug)]
pub struct RenderArgs {
    /// Data directory (or one shard).
    #[arg(long)]
    pub data: PathBuf,
    /// Output directory for the pictures.
    #[arg(long)]
    pub out: PathBuf,
    /// Pictures to draw (the first N samples with unseen vehicles, then others).
    #[arg(long, default_value_t = 8, value_parser = crate::flags::at_least_one)]
    pub limit: usize,
    /// Draw predictions from this `eval --dump` file instead of computing the baselines.
    #[arg(long)]
    pub dump: Option<PathBuf>,
}

impl RenderArgs {
    /// Draws the pictures.
    pub fn run(&self) -> Result<()> {
        let (data_dir, out, limit, dump) = (
            self.data.as_path(),
            self.out.as_path(),
            self.limit,
            self.dump.as_deref(),
        );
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
                None => {
                    let mut maps: Vec<(&str, Vec<u8>)> = baselines::ALL
                        .iter()
                        .map(|&b| {
                            (
                                baselines::name(b),
                                baselines::predict(b, &data.agents(i), &data.drivable(i)),
                            )
                        })
                        .collect();
                    let ci = InflowMethod {
                        v_in: inflow::DEFAULT_V_IN,
                    };
                    maps.push(("ci", ci.predict(&data, i)?));
                    maps
                }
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
}
