//! Every method's MR–aggressiveness trade-off, compared where it matters:
//! at the same aggressiveness (`DESIGN.md`, "MR is read against
//! aggressiveness, never alone").
//!
//! Each method moves along its curve by one knob family:
//! - physics (CV, CA, CM, CY): a time shift `k` (`P' = clip(P − k, 0, T)` on
//!   cells with `P > 0`) and a 1-cell dilation over drivable cells;
//! - `ci`: its entry speed `v_in` and a time shift;
//! - the float model: a head-bias shift (the logit lowered by `s`, as
//!   `eomap margin` does);
//! - the int8 model: its head table's offset (`o` eighths of a step off
//!   every entry between 0 and `T`, as `quantize --max-later` does),
//!   applied exactly to its offset-0 map.
//!
//! Each knob's metrics are sums over samples ([`Sums`]), added to chunk by
//! chunk as a set streams by, so memory does not grow with the sets.
//!
//! Operating points are chosen on the calibration set and read on the
//! validation set: for each aggressiveness budget, the knob with the lowest
//! calibration MR within it; for each MR target, the knob with the lowest
//! calibration aggressiveness that meets it. Beside every UR stands the UR
//! of the trivial map (every decided cell one code below `T`) on the same
//! samples: a UR near it says nothing.

use crate::data::shard::Shard;
use crate::eval::baselines::{self, Baseline};
use crate::eval::inflow;
use crate::eval::metrics::{Metrics, Row};
use crate::eval::oracle::{self, ArrivalTable};
use eomap::geometry::{CELLS, GRID, T};
use fixed::types::U5F3;
use rayon::prelude::*;
use serde::Serialize;

/// Aggressiveness budgets of the table.
pub const BUDGETS: [f64; 6] = [3.0, 4.0, 6.0, 8.0, 10.0, 13.0];
/// MR targets of the table, %.
pub const MR_TARGETS: [f64; 3] = [1.0, 0.6, 0.3];

const FREE: u8 = (T * 8) as u8;

/// A point on a method's curve: which knob, at which value.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "knob", rename_all = "snake_case")]
pub enum Knob {
    /// Physics: earlier by `steps` (later if negative), after an optional 1-cell dilation.
    Shift {
        /// Steps earlier.
        steps: i32,
        /// Dilate by one cell first.
        dilate: bool,
    },
    /// `ci`: entry speed and a time shift.
    Inflow {
        /// m/s.
        v_in: f32,
        /// Steps earlier.
        steps: i32,
    },
    /// Float: logits taken off the head's bias.
    HeadBias {
        /// Logits.
        logits: f64,
    },
    /// Float with a distributional head: the decision's trade-off.
    Tradeoff {
        /// Miss probability one step of aggressiveness is worth.
        lambda: f64,
    },
    /// int8: eighths of a step taken off the head table (added if negative).
    HeadOffset {
        /// Eighths of a step.
        eighths: i16,
    },
    /// A distributional model at a trade-off, its map then never later than
    /// the physics prior channel's step moved `steps` earlier ([`floor_by_prior`]).
    TradeoffFloor {
        /// Miss probability one step of aggressiveness is worth.
        lambda: f64,
        /// Steps the prior's step is moved earlier.
        steps: u8,
    },
}

impl Knob {
    /// Short text for tables.
    pub fn describe(&self) -> String {
        match *self {
            Knob::Shift { steps, dilate } => format!("shift {steps:+}{}", if dilate { ", dilated" } else { "" }),
            Knob::Inflow { v_in, steps } => format!("v_in {v_in} m/s, shift {steps:+}"),
            Knob::HeadBias { logits } => format!("bias {:+.2}", -logits),
            Knob::Tradeoff { lambda } => format!("lambda {lambda:.2e}"),
            Knob::HeadOffset { eighths } => format!("offset {eighths}/8"),
            Knob::TradeoffFloor { lambda, steps } => format!("lambda {lambda:.2e}, CM floor -{steps}"),
        }
    }
}

/// A method's maps before any knob, for one data set.
pub enum Base {
    /// A physics baseline's map per sample.
    Physics(Vec<Vec<u8>>),
    /// CM's map (known-occupied cells 0) and the upstream distances per sample.
    Inflow(Vec<(Vec<u8>, Vec<Option<f32>>)>),
    /// The float model's maps for each head-bias shift tried (computed by the float layer).
    Float(Vec<(f64, Vec<Vec<u8>>)>),
    /// A distributional float model's maps for each trade-off tried.
    Cdf(Vec<(f64, Vec<Vec<u8>>)>),
    /// The int8 model's offset-0 map per sample.
    Int8(Vec<Vec<u8>>),
    /// A distributional model's maps (float, or int8 without its floor) for
    /// each trade-off tried, to be floored by the prior channel at each of
    /// [`FLOOR_STEPS`], as the kernel floors them ([`floor_by_prior`]).
    CdfFloor(Vec<(f64, Vec<Vec<u8>>)>),
    /// The seen-future oracle ([`oracle`]): every sample's cell keys, and
    /// the decisions of its arrival table (counted on the calibration set,
    /// shared by both sets) at each trade-off tried.
    Oracle {
        /// Per sample, per cell.
        keys: Vec<Vec<oracle::Key>>,
        /// Each trade-off tried, with every decision of the arrival table
        /// `Pr(E_unseen ≤ j | key)` at it.
        decisions: Vec<(f64, oracle::Decisions)>,
    },
}

/// Steps earlier the prior is moved for [`Base::CdfFloor`]'s knobs.
pub const FLOOR_STEPS: [u8; 5] = [0, 1, 2, 3, 4];

/// The seen-future oracles' bases on the calibration and validation sets,
/// their arrival tables counted on `calib`, moved along by `lambdas`.
pub struct OracleBases {
    /// Told the unseen vehicles' arrival by distance to the edge.
    pub plain: (Base, Base),
    /// Told each scene's arrival rate too ([`oracle::keys_by_rate`]);
    /// `None` unless both sets are simulated.
    pub by_rate: Option<(Base, Base)>,
}

/// Both oracles' bases, the sets' distance keys computed once for both.
pub fn oracle_bases(calib: &Shard, val: &Shard, lambdas: &[f64]) -> OracleBases {
    let mut tables = OracleTables::default();
    tables.add(calib);
    let decisions = tables.decisions(lambdas);
    let (c, c_rate) = decisions.bases(calib);
    let (v, v_rate) = decisions.bases(val);
    OracleBases {
        plain: (c, v),
        by_rate: c_rate.zip(v_rate),
    }
}

/// The oracles' arrival tables, counted on a calibration set chunk by chunk
/// ([`OracleTables::add`]): by distance, and by distance and arrival rate
/// while every sample so far names its simulated scene.
#[derive(Clone, Debug)]
pub struct OracleTables {
    plain: oracle::ArrivalCounts,
    by_rate: Option<oracle::ArrivalCounts>,
}

impl Default for OracleTables {
    fn default() -> Self {
        Self {
            plain: oracle::ArrivalCounts::new(oracle::KEYS),
            by_rate: Some(oracle::ArrivalCounts::new(oracle::RATE_KEYS)),
        }
    }
}

impl OracleTables {
    /// Counts the samples of `chunk`.
    pub fn add(&mut self, chunk: &Shard) {
        let keys = oracle::keys(chunk);
        self.plain.add(chunk, &keys);
        let by_rate = oracle::keys_by_rate(chunk, &keys);
        self.by_rate = self.by_rate.take().zip(by_rate).map(|(mut counts, rate_keys)| {
            counts.add(chunk, &rate_keys);
            counts
        });
    }

    /// Every decision of both tables at each of `lambdas`.
    pub fn decisions(&self, lambdas: &[f64]) -> OracleDecisions {
        let at = |table: ArrivalTable| lambdas.iter().map(|&l| (l, table.decisions(l))).collect();
        OracleDecisions {
            plain: at(self.plain.table()),
            by_rate: self.by_rate.as_ref().map(|c| at(c.table())),
        }
    }
}

/// The oracles' decisions at each trade-off tried ([`OracleTables::decisions`]).
#[derive(Clone, Debug)]
pub struct OracleDecisions {
    plain: Vec<(f64, oracle::Decisions)>,
    by_rate: Option<Vec<(f64, oracle::Decisions)>>,
}

impl OracleDecisions {
    /// Whether the calibration set told the arrival rate (all of it simulated).
    pub fn has_rate(&self) -> bool {
        self.by_rate.is_some()
    }

    /// The rate oracle's base of no sample: its knobs, for a chunk it cannot read.
    pub fn no_samples(&self) -> Base {
        Base::Oracle {
            keys: Vec::new(),
            decisions: self.by_rate.clone().unwrap_or_else(|| self.plain.clone()),
        }
    }

    /// Both oracles' bases on `chunk`: the rate's `None` when it was not
    /// counted or a sample of `chunk` names no simulated scene.
    pub fn bases(&self, chunk: &Shard) -> (Base, Option<Base>) {
        let keys = oracle::keys(chunk);
        let by_rate = self
            .by_rate
            .as_ref()
            .zip(oracle::keys_by_rate(chunk, &keys))
            .map(|(decisions, keys)| Base::Oracle {
                keys,
                decisions: decisions.clone(),
            });
        let plain = Base::Oracle {
            keys,
            decisions: self.plain.clone(),
        };
        (plain, by_rate)
    }
}

/// The physics models' and `ci`'s bases on `data`.
pub fn rule_bases(data: &Shard) -> Vec<(String, Base)> {
    let mut out: Vec<(String, Base)> = baselines::ALL
        .iter()
        .map(|&b| (baselines::name(b).to_string(), Base::Physics(physics_maps(data, b))))
        .collect();
    let inflow_base = (0..data.len())
        .into_par_iter()
        .map(|i| (inflow::base_map(data, i), inflow::upstream_distances(data.input(i))))
        .collect();
    out.push(("ci".to_string(), Base::Inflow(inflow_base)));
    out
}

fn physics_maps(data: &Shard, b: Baseline) -> Vec<Vec<u8>> {
    (0..data.len())
        .into_par_iter()
        .map(|i| baselines::predict(b, &data.agents(i), &data.drivable(i)))
        .collect()
}

/// The knobs tried for a base.
pub fn knobs(base: &Base) -> Vec<Knob> {
    match base {
        Base::Physics(_) => (-10..=15)
            .flat_map(|steps| [false, true].map(|dilate| Knob::Shift { steps, dilate }))
            .collect(),
        Base::Inflow(_) => [5.0f32, 7.5, 10.0, inflow::DEFAULT_V_IN, 15.0, 20.0, 30.0, 45.0, 60.0]
            .iter()
            .flat_map(|&v_in| (-10..=10).map(move |steps| Knob::Inflow { v_in, steps }))
            .collect(),
        Base::Float(maps) => maps.iter().map(|(s, _)| Knob::HeadBias { logits: *s }).collect(),
        Base::Cdf(maps) => maps.iter().map(|(l, _)| Knob::Tradeoff { lambda: *l }).collect(),
        Base::Oracle { decisions, .. } => decisions.iter().map(|&(lambda, _)| Knob::Tradeoff { lambda }).collect(),
        Base::CdfFloor(maps) => maps
            .iter()
            .flat_map(|(l, _)| FLOOR_STEPS.map(|steps| Knob::TradeoffFloor { lambda: *l, steps }))
            .collect(),
        // From the whole horizon later (every entry but 0 at `T`) to 5 steps earlier.
        Base::Int8(_) => (-(FREE as i16)..=40)
            .step_by(2)
            .map(|eighths| Knob::HeadOffset { eighths })
            .collect(),
    }
}

/// Earlier by `steps` (later if negative) on cells with `P > 0`.
pub fn shift(bits: &mut [u8], steps: i32) {
    for b in bits.iter_mut().filter(|b| **b > 0) {
        *b = (*b as i32 - 8 * steps).clamp(0, FREE as i32) as u8;
    }
}

/// Each cell with `P > 0` takes the earliest time in its 3x3 neighbourhood of drivable cells.
pub fn dilate(bits: &[u8], drivable: &[bool]) -> Vec<u8> {
    let mut out = bits.to_vec();
    for r in 0..GRID {
        for c in 0..GRID {
            let i = r * GRID + c;
            if bits[i] == 0 {
                continue;
            }
            for (dr, dc) in (-1i32..=1).flat_map(|dr| (-1i32..=1).map(move |dc| (dr, dc))) {
                let (rr, cc) = (r as i32 + dr, c as i32 + dc);
                if (0..GRID as i32).contains(&rr) && (0..GRID as i32).contains(&cc) {
                    let j = rr as usize * GRID + cc as usize;
                    if drivable[j] {
                        out[i] = out[i].min(bits[j]);
                    }
                }
            }
        }
    }
    out
}

/// The int8 map with its head table lowered by `eighths` (raised if
/// negative), applied to its offset-0 map: what the quantizer's offset does
/// to every table entry (0 and `T` stay; lowered, nothing above 0 goes
/// below 1/8; raised, nothing goes past `T`).
pub fn lower_table(bits: &[u8], eighths: i16) -> Vec<u8> {
    bits.iter()
        .map(|&b| eomap::ops::head::offset_entry(b, eighths))
        .collect()
}

/// Never later than the physics prior: the kernel's floor
/// ([`eomap::ops::floor::floor_by_prior`]) on a map of U5F3 bits, with the
/// prior plane of `raster` (channel-major values); a raster too short to
/// hold the plane floors nothing.
pub fn floor_by_prior(bits: &mut [u8], raster: &[i8], steps: u8) {
    let prior = raster
        .get(eomap::channel::PRIOR * CELLS..(eomap::channel::PRIOR + 1) * CELLS)
        .unwrap_or_default();
    let mut cells: Vec<U5F3> = bits.iter().map(|&b| U5F3::from_bits(b)).collect();
    eomap::ops::floor::floor_by_prior(&mut cells, prior, steps);
    for (b, c) in bits.iter_mut().zip(cells) {
        *b = c.to_bits();
    }
}

/// Sample `i`'s map of `base` at `knob`.
fn map_at(base: &Base, knob: Knob, data: &Shard, i: usize) -> Vec<u8> {
    match (base, knob) {
        (Base::Physics(maps), Knob::Shift { steps, dilate: d }) => {
            let mut m = if d {
                dilate(&maps[i], &data.drivable(i))
            } else {
                maps[i].clone()
            };
            shift(&mut m, steps);
            m
        }
        (Base::Inflow(bases), Knob::Inflow { v_in, steps }) => {
            let (cm, distances) = &bases[i];
            let mut m = inflow::predict(cm, distances, v_in);
            shift(&mut m, steps);
            m
        }
        (Base::Float(maps), Knob::HeadBias { logits: at }) | (Base::Cdf(maps), Knob::Tradeoff { lambda: at }) => maps
            .iter()
            .find(|(s, _)| *s == at)
            .map(|(_, m)| m[i].clone())
            .unwrap_or_default(),
        (Base::Int8(maps), Knob::HeadOffset { eighths }) => lower_table(&maps[i], eighths),
        (Base::Oracle { keys, decisions }, Knob::Tradeoff { lambda }) => decisions
            .iter()
            .find(|(l, _)| *l == lambda)
            .zip(keys.get(i))
            .map(|((_, d), k)| d.map(data, i, k))
            .unwrap_or_default(),
        (Base::CdfFloor(maps), Knob::TradeoffFloor { lambda, steps }) => {
            let mut m = maps
                .iter()
                .find(|(l, _)| *l == lambda)
                .map(|(_, m)| m[i].clone())
                .unwrap_or_default();
            floor_by_prior(&mut m, data.input(i), steps);
            m
        }
        _ => Vec::new(),
    }
}

/// Metrics of `base` at `knob` over `data`.
pub fn row_at(base: &Base, knob: Knob, data: &Shard) -> Row {
    metrics_at(base, knob, data).row()
}

/// The sums behind [`row_at`].
fn metrics_at(base: &Base, knob: Knob, data: &Shard) -> Metrics {
    (0..data.len())
        .into_par_iter()
        .fold(Metrics::default, |mut m, i| {
            m.add_sample(&map_at(base, knob, data, i), data, i);
            m
        })
        .reduce(Metrics::default, |a, b| a.merge(&b))
}

/// The trivial map's metrics: every decided cell one code below `T`, the rest 0.
pub fn trivial_row(data: &Shard) -> Row {
    trivial_metrics(data).row()
}

/// The sums behind [`trivial_row`], to add up chunk by chunk.
pub fn trivial_metrics(data: &Shard) -> Metrics {
    (0..data.len())
        .into_par_iter()
        .fold(Metrics::default, |mut m, i| {
            let map: Vec<u8> = data.decided(i).iter().map(|&d| if d { FREE - 1 } else { 0 }).collect();
            debug_assert_eq!(map.len(), CELLS);
            m.add_sample(&map, data, i);
            m
        })
        .reduce(Metrics::default, |a, b| a.merge(&b))
}

/// One method's metrics on one set at every knob (and at its shipped
/// knob), summed as the set's chunks stream by: memory holds the sums,
/// never the maps of more than one chunk.
#[derive(Clone, Debug)]
pub struct Sums {
    knobs: Vec<Knob>,
    shipped: Option<Knob>,
    metrics: Vec<Metrics>,
    shipped_metrics: Metrics,
}

impl Sums {
    /// Nothing summed yet, for `base`'s knobs ([`knobs`]) and `shipped`.
    pub fn new(base: &Base, shipped: Option<Knob>) -> Self {
        let knobs = knobs(base);
        Self {
            metrics: vec![Metrics::default(); knobs.len()],
            knobs,
            shipped,
            shipped_metrics: Metrics::default(),
        }
    }

    /// Adds the samples of `chunk`, whose maps before any knob `base` holds:
    /// sample by sample, every knob's map (sharing what the knobs share,
    /// [`for_each_knob_map`]) into its sums.
    pub fn add(&mut self, base: &Base, chunk: &Shard) {
        let knobs: Vec<Knob> = self.knobs.iter().copied().chain(self.shipped).collect();
        let empty = || vec![Metrics::default(); knobs.len()];
        let sums = (0..chunk.len())
            .into_par_iter()
            .fold(empty, |mut sums, i| {
                let drivable = chunk.drivable(i);
                let (eom, unseen) = (chunk.eom(i), chunk.unseen(i));
                for_each_knob_map(base, &knobs, chunk, i, &drivable, |k, map| {
                    if let Some(m) = sums.get_mut(k) {
                        m.add(map, eom, unseen, &drivable);
                    }
                });
                sums
            })
            .reduce(empty, |a, b| a.into_iter().zip(&b).map(|(x, y)| x.merge(y)).collect());
        let mut sums = sums.into_iter();
        for m in self.metrics.iter_mut() {
            *m = std::mem::take(m).merge(&sums.next().unwrap_or_default());
        }
        if let Some(shipped) = sums.next() {
            self.shipped_metrics = std::mem::take(&mut self.shipped_metrics).merge(&shipped);
        }
    }
}

/// Calls `f(k, map)` with sample `i`'s map of `base` at each of `knobs`
/// (`drivable` its drivable cells), as [`map_at`] makes them, computing
/// what several knobs share once: a physics map's dilation, `ci`'s map
/// at each entry speed; a model's maps are lent, not copied.
fn for_each_knob_map(
    base: &Base,
    knobs: &[Knob],
    data: &Shard,
    i: usize,
    drivable: &[bool],
    mut f: impl FnMut(usize, &[u8]),
) {
    match base {
        Base::Physics(maps) => {
            let Some(plain) = maps.get(i) else { return };
            let mut dilated: Option<Vec<u8>> = None;
            for (k, &knob) in knobs.iter().enumerate() {
                if let Knob::Shift { steps, dilate: d } = knob {
                    let from = if d {
                        dilated.get_or_insert_with(|| dilate(plain, drivable))
                    } else {
                        plain
                    };
                    let mut m = from.clone();
                    shift(&mut m, steps);
                    f(k, &m);
                }
            }
        }
        Base::Inflow(bases) => {
            let Some((cm, distances)) = bases.get(i) else { return };
            let mut at_speed: Vec<(f32, Vec<u8>)> = Vec::new();
            for (k, &knob) in knobs.iter().enumerate() {
                if let Knob::Inflow { v_in, steps } = knob {
                    let at = match at_speed.iter().position(|(v, _)| *v == v_in) {
                        Some(at) => at,
                        None => {
                            at_speed.push((v_in, inflow::predict(cm, distances, v_in)));
                            at_speed.len() - 1
                        }
                    };
                    let mut m = at_speed[at].1.clone();
                    shift(&mut m, steps);
                    f(k, &m);
                }
            }
        }
        Base::Float(maps) | Base::Cdf(maps) => {
            for (k, &knob) in knobs.iter().enumerate() {
                let at = match knob {
                    Knob::HeadBias { logits } => logits,
                    Knob::Tradeoff { lambda } => lambda,
                    _ => continue,
                };
                if let Some(map) = maps.iter().find(|(s, _)| *s == at).and_then(|(_, m)| m.get(i)) {
                    f(k, map);
                }
            }
        }
        _ => {
            for (k, &knob) in knobs.iter().enumerate() {
                f(k, &map_at(base, knob, data, i));
            }
        }
    }
}

/// The curve of one method from its sums on both sets (the same knobs):
/// every knob's point, the operating points chosen on the calibration set.
pub fn curve_of_sums(method: &str, calib: &Sums, val: &Sums) -> Curve {
    let points: Vec<Point> = calib
        .knobs
        .iter()
        .zip(calib.metrics.iter().zip(&val.metrics))
        .map(|(&knob, (c, v))| Point {
            knob,
            calib: c.row(),
            val: v.row(),
        })
        .collect();
    let shipped = calib.shipped.map(|knob| Point {
        knob,
        calib: calib.shipped_metrics.row(),
        val: val.shipped_metrics.row(),
    });
    let at_aggressiveness = BUDGETS.iter().map(|&b| lowest_mr_within(&points, b)).collect();
    let at_mr = MR_TARGETS
        .iter()
        .map(|&t| least_aggressive_meeting(&points, t))
        .collect();
    let val: Vec<(f64, f64)> = points.iter().map(|p| (p.val.aggressiveness, p.val.mr)).collect();
    let best_case_at_aggressiveness = BUDGETS.iter().map(|&b| best_case_within(&val, b)).collect();
    Curve {
        method: method.to_string(),
        points,
        shipped,
        at_aggressiveness,
        at_mr,
        best_case_at_aggressiveness,
    }
}

/// A knob's metrics on both sets.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Point {
    /// The knob.
    #[serde(flatten)]
    pub knob: Knob,
    /// On the calibration set.
    pub calib: Row,
    /// On the validation set.
    pub val: Row,
}

/// One method's curve and the operating points chosen on it.
#[derive(Clone, Debug, Serialize)]
pub struct Curve {
    /// Method name.
    pub method: String,
    /// Every knob tried.
    pub points: Vec<Point>,
    /// The knob as shipped (physics and `ci` as `eval` runs them, the
    /// models as shipped); none for the oracle, which ships nothing.
    pub shipped: Option<Point>,
    /// For each budget of [`BUDGETS`]: the point with the lowest calibration MR within it.
    pub at_aggressiveness: Vec<Option<Point>>,
    /// For each target of [`MR_TARGETS`]: the point with the lowest calibration aggressiveness meeting it.
    pub at_mr: Vec<Option<Point>>,
    /// For each budget of [`BUDGETS`]: the best case on validation
    /// ([`best_case_within`]), chosen there, not on calibration.
    pub best_case_at_aggressiveness: Vec<Option<BestCase>>,
}

/// The lowest MR a method's curve reaches within a budget on the
/// validation set itself, two of its points mixed over cells.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BestCase {
    /// MR %, on validation.
    pub mr: f64,
    /// Aggressiveness, on validation: the budget itself unless no point reaches it.
    pub aggressiveness: f64,
}

/// The curve of one method: every knob measured on both sets, the
/// operating points chosen on `calib` (each set whole, [`curve_of_sums`]).
pub fn curve(method: &str, calib: (&Base, &Shard), val: (&Base, &Shard), shipped: Option<Knob>) -> Curve {
    let sums = |(base, data): (&Base, &Shard)| {
        let mut s = Sums::new(base, shipped);
        s.add(base, data);
        s
    };
    curve_of_sums(method, &sums(calib), &sums(val))
}

/// The lowest MR within `budget` on a set's own `(aggressiveness, MR)`
/// points, where a map may also take one point on a share `w` of its cells
/// and another on the rest: MR and aggressiveness are sums over cells, so
/// such a map sits, on average, on the line between the two. That reads
/// every method at the budget itself, free of where a calibration set's
/// choice lands, so methods compare on even terms; it is a best case (the
/// set chose its own points), not an operating point.
pub fn best_case_within(points: &[(f64, f64)], budget: f64) -> Option<BestCase> {
    let mut best: Option<BestCase> = None;
    let mut consider = |c: BestCase| {
        if best.is_none_or(|b| {
            (c.mr, c.aggressiveness)
                .total_cmp_pair(&(b.mr, b.aggressiveness))
                .is_lt()
        }) {
            best = Some(c);
        }
    };
    for &(a_lo, mr_lo) in points.iter().filter(|p| p.0 <= budget) {
        consider(BestCase {
            mr: mr_lo,
            aggressiveness: a_lo,
        });
        for &(a_hi, mr_hi) in points.iter().filter(|p| p.0 > budget) {
            // The share on the lower point that spends the budget exactly.
            let w = (a_hi - budget) / (a_hi - a_lo);
            consider(BestCase {
                mr: w * mr_lo + (1.0 - w) * mr_hi,
                aggressiveness: budget,
            });
        }
    }
    best
}

/// The point with the lowest calibration MR at calibration aggressiveness ≤ `budget`.
pub fn lowest_mr_within(points: &[Point], budget: f64) -> Option<Point> {
    points
        .iter()
        .copied()
        .filter(|p| p.calib.aggressiveness <= budget)
        .min_by(|a, b| (a.calib.mr, a.calib.aggressiveness).total_cmp_pair(&(b.calib.mr, b.calib.aggressiveness)))
}

/// The point with the lowest calibration aggressiveness at calibration MR ≤ `target`.
pub fn least_aggressive_meeting(points: &[Point], target: f64) -> Option<Point> {
    points
        .iter()
        .copied()
        .filter(|p| p.calib.mr <= target)
        .min_by(|a, b| (a.calib.aggressiveness, a.calib.mr).total_cmp_pair(&(b.calib.aggressiveness, b.calib.mr)))
}

/// Lexicographic total order on pairs of floats.
trait TotalCmpPair {
    fn total_cmp_pair(&self, other: &Self) -> std::cmp::Ordering;
}

impl TotalCmpPair for (f64, f64) {
    fn total_cmp_pair(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0).then(self.1.total_cmp(&other.1))
    }
}

/// The tables `eomap frontier` prints: lowest MR at each aggressiveness
/// budget, lowest aggressiveness at each MR target, read on the validation
/// set, with UR0.5 at each point and the trivial map's UR beside.
pub fn format_tables(curves: &[Curve], trivial: &Row) -> String {
    // The method column fits the longest name (`oracle+rate`, `float+cm`).
    let w = curves.iter().map(|c| c.method.len()).max().unwrap_or(0).max(6);
    let budgets: Vec<String> = BUDGETS.iter().map(|b| format!("<= {b}")).collect();
    let mut s = String::from("lowest MR % (validation) at aggressiveness <= budget, operating point chosen on calibration; UR0.5 in brackets\n");
    s += &table(curves, w, &budgets, 16, |c| {
        c.at_aggressiveness
            .iter()
            .map(|p| p.map(|p| format!("{:.2} ({:.1}) {:.1}", p.val.mr, p.val.ur_05, p.val.aggressiveness)))
            .collect()
    });
    s += "(each cell: MR (UR0.5) aggressiveness, on validation)\n\n";
    s += "best case: lowest MR % within each budget on validation's own curve, two points mixed over cells (chosen on validation: for comparing methods, not an operating point)\n";
    s += &table(curves, w, &budgets, 11, |c| {
        c.best_case_at_aggressiveness
            .iter()
            .map(|p| p.map(|p| format!("{:.2} {:.1}", p.mr, p.aggressiveness)))
            .collect()
    });
    s += "(each cell: MR aggressiveness)\n\n";
    s += "lowest aggressiveness (validation) at MR <= target, operating point chosen on calibration; (MR, UR0.5)\n";
    let targets: Vec<String> = MR_TARGETS.iter().map(|t| format!("MR <= {t} %")).collect();
    s += &table(curves, w, &targets, 22, |c| {
        c.at_mr
            .iter()
            .map(|p| p.map(|p| format!("{:.2} (MR {:.2}, {:.1})", p.val.aggressiveness, p.val.mr, p.val.ur_05)))
            .collect()
    });
    s += &format!(
        "\ntrivial map (every decided cell one code below T) on validation: UR0.3 {:.1}, UR0.5 {:.1}, UR0.7 {:.1} %, MR {:.2} %, aggressiveness {:.2}\n",
        trivial.ur_03, trivial.ur_05, trivial.ur_07, trivial.mr, trivial.aggressiveness
    );
    s += "as shipped (validation):\n";
    for c in curves {
        let Some(shipped) = &c.shipped else { continue };
        let r = &shipped.val;
        s += &format!(
            "  {:<w$} {:<26} MR {:.2} %, aggressiveness {:.2}, UR0.5 {:.1}\n",
            c.method.to_uppercase(),
            shipped.knob.describe(),
            r.mr,
            r.aggressiveness,
            r.ur_05
        );
    }
    s
}

/// One table of [`format_tables`]: a row per curve (its name `name_width`
/// wide), a column per heading (`cell_width` wide), `-` where a curve has
/// no cell.
fn table(
    curves: &[Curve],
    name_width: usize,
    headings: &[String],
    cell_width: usize,
    cells: impl Fn(&Curve) -> Vec<Option<String>>,
) -> String {
    let mut s = format!("{:<name_width$}", "method");
    for h in headings {
        s += &format!(" {h:>cell_width$}");
    }
    s.push('\n');
    for c in curves {
        s += &format!("{:<name_width$}", c.method.to_uppercase());
        for cell in cells(c) {
            s += &format!(" {:>cell_width$}", cell.as_deref().unwrap_or("-"));
        }
        s.push('\n');
    }
    s
}

/// The lower envelope of a curve on the validation set: points no other
/// point beats on both MR and aggressiveness, by aggressiveness.
pub fn pareto(points: &[Point]) -> Vec<(f64, f64)> {
    let mut v: Vec<(f64, f64)> = points.iter().map(|p| (p.val.aggressiveness, p.val.mr)).collect();
    v.sort_by(|a, b| a.total_cmp_pair(b));
    let mut front: Vec<(f64, f64)> = Vec::new();
    for (a, m) in v {
        if front.last().is_none_or(|&(_, best)| m < best) {
            front.push((a, m));
        }
    }
    front
}

/// MR (log scale) against aggressiveness, one curve per method (its
/// validation envelope), each shipped point a filled square.
pub fn plot(curves: &[Curve]) -> crate::render::Image {
    use crate::render::Image;
    // One per curve of `eomap frontier --float --int8 --floor --oracle`.
    const COLOURS: [[u8; 3]; 11] = [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [23, 190, 207],
        [227, 119, 194],
        [188, 189, 34],
        [0, 0, 0],
        [127, 127, 127],
    ];
    let (w, h, left, top) = (900.0, 560.0, 70.0, 30.0);
    let mut img = Image::new(1000, 650, [255, 255, 255]);
    let (a_max, mr_lo, mr_hi) = (16.0f64, 0.05f64, 20.0f64);
    let x = |a: f64| left + a.clamp(0.0, a_max) / a_max * w;
    let y = |mr: f64| top + (mr_hi.log10() - mr.clamp(mr_lo, mr_hi).log10()) / (mr_hi.log10() - mr_lo.log10()) * h;
    // Axes and grid.
    img.line((left, top + h), (left + w, top + h), [0, 0, 0]);
    img.line((left, top), (left, top + h), [0, 0, 0]);
    for a in (0..=16).step_by(2) {
        let xa = x(a as f64);
        img.line((xa, top + h), (xa, top + h + 5.0), [0, 0, 0]);
        img.text(xa as usize - 4, (top + h + 10.0) as usize, 2, &a.to_string(), [0, 0, 0]);
    }
    for mr in [0.1, 0.3, 1.0, 3.0, 10.0] {
        let ym = y(mr);
        img.line((left - 5.0, ym), (left + w, ym), [220, 220, 220]);
        img.text(8, ym as usize - 6, 2, &format!("{mr}"), [0, 0, 0]);
    }
    img.text(
        (left + w / 2.0) as usize - 80,
        (top + h + 34.0) as usize,
        2,
        "aggressiveness",
        [0, 0, 0],
    );
    img.text(
        8,
        6,
        2,
        "MR % (log scale), on validation; squares: as shipped",
        [0, 0, 0],
    );
    for (k, c) in curves.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        // Only what lies inside the axes: a clamped point would draw a false edge.
        let front: Vec<(f64, f64)> = pareto(&c.points)
            .into_iter()
            .filter(|&(a, mr)| a <= a_max && (mr_lo..=mr_hi).contains(&mr))
            .collect();
        for pair in front.windows(2) {
            img.line((x(pair[0].0), y(pair[0].1)), (x(pair[1].0), y(pair[1].1)), colour);
        }
        if let Some(shipped) = &c.shipped {
            let (sx, sy) = (x(shipped.val.aggressiveness), y(shipped.val.mr));
            for d in -4..=4 {
                img.line((sx - 4.0, sy + d as f64), (sx + 4.0, sy + d as f64), colour);
            }
        }
        let ly = top + 10.0 + 22.0 * k as f64;
        img.line((left + w - 150.0, ly + 6.0), (left + w - 120.0, ly + 6.0), colour);
        img.text(
            (left + w - 112.0) as usize,
            ly as usize,
            2,
            &c.method.to_uppercase(),
            colour,
        );
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;
    use eomap::channel::{prior_value, COUNT, PRIOR};

    #[test]
    fn the_best_case_mixes_the_points_either_side_of_the_budget() {
        // (aggressiveness, MR): a convex curve and one point above it.
        let points = [(2.0, 3.0), (4.0, 1.0), (8.0, 0.5), (5.0, 2.0)];
        // Halfway between 2 and 4.
        assert_eq!(
            best_case_within(&points, 3.0),
            Some(BestCase {
                mr: 2.0,
                aggressiveness: 3.0
            })
        );
        // A point at the budget is itself the best.
        assert_eq!(best_case_within(&points, 4.0).map(|b| b.mr), Some(1.0));
        // Between 4 and 8, a quarter of the way: the point at 5 is above the line.
        assert_eq!(best_case_within(&points, 5.0).map(|b| b.mr), Some(0.875));
        // Past every point: the best point there, at its own aggressiveness.
        assert_eq!(
            best_case_within(&points, 20.0),
            Some(BestCase {
                mr: 0.5,
                aggressiveness: 8.0
            })
        );
        // Short of every point: nothing is within the budget.
        assert_eq!(best_case_within(&points, 1.0), None);
        assert_eq!(best_case_within(&[], 3.0), None);
    }

    #[test]
    fn the_floor_caps_cells_the_prior_covers_and_leaves_the_rest() {
        let mut raster = vec![0i8; COUNT * CELLS];
        let prior = &mut raster[PRIOR * CELLS..];
        prior[0] = prior_value(10); // covered at step 10
        prior[1] = prior_value(2); // covered at step 2
        prior[2] = prior_value(20);
        let mut bits = vec![240u8, 240, 40, 240];
        floor_by_prior(&mut bits, &raster, 3);
        // Step 10 - 3 = 7, step 2 - 3 clamps to 0, an earlier map (5) stays, an uncovered cell stays free.
        assert_eq!(bits, [56, 0, 40, 240]);
        let mut bits = vec![240u8; 4];
        floor_by_prior(&mut bits, &raster, 0);
        assert_eq!(bits, [80, 16, 160, 240]);
        // A short raster floors nothing rather than panicking.
        let mut bits = vec![240u8; 4];
        floor_by_prior(&mut bits, &raster[..10], 0);
        assert_eq!(bits, [240; 4]);
    }

    #[test]
    fn shifts_move_only_cells_not_occupied_now_and_stay_in_range() {
        let mut m = vec![0u8, 8, 80, FREE];
        shift(&mut m, 3);
        assert_eq!(m, [0, 0, 56, FREE - 24]);
        let mut m = vec![0u8, 8, FREE - 8];
        shift(&mut m, -2);
        assert_eq!(m, [0, 24, FREE]);
    }

    #[test]
    fn lowering_the_table_keeps_0_and_t_and_soon_above_0() {
        assert_eq!(lower_table(&[0, 1, 5, 100, FREE], 4), [0, 1, 1, 96, FREE]);
        assert_eq!(lower_table(&[0, 1, 100, 236, FREE], -8), [0, 9, 108, FREE, FREE]);
    }

    #[test]
    fn dilation_spreads_the_earliest_drivable_neighbour() {
        let mut bits = vec![FREE; CELLS];
        bits[GRID + 1] = 40;
        bits[0] = 0; // off-road: not drivable, does not spread
        let mut drivable = vec![true; CELLS];
        drivable[0] = false;
        let d = dilate(&bits, &drivable);
        assert_eq!(d[2], 40);
        assert_eq!(d[2 * GRID + 2], 40);
        assert_eq!(d[1], 40);
        assert_eq!(d[3], FREE);
        assert_eq!(d[0], 0);
    }

    /// Operating points are chosen on the calibration rows and read on the
    /// validation rows: a knob that looks best on validation but breaks the
    /// budget on calibration is not chosen.
    #[test]
    fn the_choice_is_made_on_calibration_and_read_on_validation() {
        let p = |steps, calib: Row, val: Row| Point {
            knob: Knob::Shift { steps, dilate: false },
            calib,
            val,
        };
        let points = vec![
            p(0, Row::of(2.0, 2.5), Row::of(1.9, 2.6)),
            p(1, Row::of(1.5, 3.5), Row::of(0.5, 2.9)), // over budget 3 on calibration
            p(2, Row::of(1.0, 5.0), Row::of(0.9, 5.2)),
        ];
        let pick = |budget: f64| lowest_mr_within(&points, budget).map(|q| q.val.mr);
        assert_eq!(pick(3.0), Some(1.9));
        assert_eq!(pick(6.0), Some(0.9));
        assert_eq!(pick(2.0), None);
        let least = |target: f64| least_aggressive_meeting(&points, target).map(|q| q.val.aggressiveness);
        assert_eq!(least(1.6), Some(2.9));
        assert_eq!(least(1.2), Some(5.2));
        assert_eq!(least(0.5), None);
        let front = pareto(&points);
        assert_eq!(front, vec![(2.6, 1.9), (2.9, 0.5)]);
    }
}
