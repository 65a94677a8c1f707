//! Each knob's metrics summed over a set as its chunks stream by, and the
//! curve made of them.

use super::knobs::{dilate, floor_by_caps, floor_caps, knobs, map_at, shift, Base, FLOOR_DILATIONS};
use super::points::{best_case_within, least_aggressive_meeting, lowest_mr_within, Curve, Point};
use super::{Knob, BUDGETS, FREE, MR_TARGETS};
use crate::data::shard::Shard;
use crate::eval::inflow;
use crate::eval::metrics::{Metrics, Row};
use eomap::geometry::CELLS;
use rayon::prelude::*;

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
        Base::CdfFloor(maps) => {
            let raster = data.input(i);
            let mut caps: [Option<Vec<u8>>; FLOOR_DILATIONS.len()] = Default::default();
            for (k, &knob) in knobs.iter().enumerate() {
                let Knob::TradeoffFloor {
                    lambda,
                    steps,
                    dilation,
                } = knob
                else {
                    continue;
                };
                let Some(map) = maps.iter().find(|(l, _)| *l == lambda).and_then(|(_, m)| m.get(i)) else {
                    continue;
                };
                let Some(caps) = caps.get_mut(usize::from(dilation)) else {
                    continue;
                };
                let caps = caps.get_or_insert_with(|| floor_caps(raster, dilation));
                let mut m = map.clone();
                floor_by_caps(&mut m, caps, steps);
                f(k, &m);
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
