//! Each method's maps before any knob ([`Base`]), the knobs tried on
//! each, and what a knob does to a map.

use super::{Knob, FREE};
use crate::data::shard::Shard;
use crate::eval::baselines::{self, Baseline};
use crate::eval::{inflow, oracle};
use eomap::geometry::{CELLS, GRID};
use eomap::ops::floor::Floor;
use fixed::types::U5F3;
use rayon::prelude::*;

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
    /// [`FLOOR_STEPS`] and [`FLOOR_DILATIONS`], as the kernel floors them
    /// ([`floor_by_prior`]).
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

/// Cells the prior is dilated by for [`Base::CdfFloor`]'s knobs: the
/// kernel's every dilation, 0 to [`eomap::ops::floor::MAX_DILATION`] (the
/// index of each is its value).
pub const FLOOR_DILATIONS: [u8; eomap::ops::floor::MAX_DILATION as usize + 1] = {
    let mut all = [0; eomap::ops::floor::MAX_DILATION as usize + 1];
    let mut d = 0;
    while d < all.len() {
        all[d] = d as u8;
        d += 1;
    }
    all
};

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
            .flat_map(|(l, _)| {
                FLOOR_STEPS.into_iter().flat_map(move |steps| {
                    FLOOR_DILATIONS.map(|dilation| Knob::TradeoffFloor {
                        lambda: *l,
                        steps,
                        dilation,
                    })
                })
            })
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
/// ([`eomap::ops::floor::apply`]) on a map of U5F3 bits, with the prior and
/// drivable planes of `raster` (channel-major values); a raster too short
/// to hold the planes floors nothing.
pub fn floor_by_prior(bits: &mut [u8], raster: &[i8], floor: Floor) {
    let plane = |c: usize| raster.get(c * CELLS..(c + 1) * CELLS);
    let (Some(prior), Some(drivable)) = (plane(eomap::channel::PRIOR), plane(eomap::channel::DRIVABLE)) else {
        return;
    };
    let mut cells: Vec<U5F3> = bits.iter().map(|&b| U5F3::from_bits(b)).collect();
    eomap::ops::floor::apply(&mut cells, prior, drivable, floor);
    for (b, c) in bits.iter_mut().zip(cells) {
        *b = c.to_bits();
    }
}

/// Each cell's cap under the floor at 0 steps dilated by `dilation`
/// cells, [`FREE`] where there is none: the kernel's floor of the free
/// map. With [`floor_by_caps`] it floors many maps of one sample at any
/// steps.
pub fn floor_caps(raster: &[i8], dilation: u8) -> Vec<u8> {
    let mut caps = vec![FREE; CELLS];
    floor_by_prior(&mut caps, raster, Floor { steps: 0, dilation });
    caps
}

/// [`floor_by_prior`] at `steps` from the caps [`floor_caps`] made: each
/// cell below [`FREE`] there caps the map at its value `steps` earlier.
pub fn floor_by_caps(bits: &mut [u8], caps: &[u8], steps: u8) {
    for (b, &c) in bits.iter_mut().zip(caps) {
        if c < FREE {
            *b = (*b).min(c.saturating_sub(8 * steps));
        }
    }
}

/// Short text for a floor, as tables print it.
pub fn describe_floor(floor: Floor) -> String {
    match floor.dilation {
        0 => format!("CM floor -{}", floor.steps),
        1 => format!("CM floor -{}, dilated 1 cell", floor.steps),
        d => format!("CM floor -{}, dilated {d} cells", floor.steps),
    }
}

/// Sample `i`'s map of `base` at `knob`.
pub(super) fn map_at(base: &Base, knob: Knob, data: &Shard, i: usize) -> Vec<u8> {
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
        (
            Base::CdfFloor(maps),
            Knob::TradeoffFloor {
                lambda,
                steps,
                dilation,
            },
        ) => {
            let mut m = maps
                .iter()
                .find(|(l, _)| *l == lambda)
                .map(|(_, m)| m[i].clone())
                .unwrap_or_default();
            floor_by_prior(&mut m, data.input(i), Floor { steps, dilation });
            m
        }
        _ => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eomap::channel::{prior_value, COUNT, PRIOR};

    #[test]
    fn the_floor_caps_cells_the_prior_covers_and_leaves_the_rest() {
        let mut raster = vec![0i8; COUNT * CELLS];
        let prior = &mut raster[PRIOR * CELLS..];
        prior[0] = prior_value(10); // covered at step 10
        prior[1] = prior_value(2); // covered at step 2
        prior[2] = prior_value(20);
        let mut bits = vec![240u8, 240, 40, 240];
        floor_by_prior(&mut bits, &raster, Floor::plain(3));
        // Step 10 - 3 = 7, step 2 - 3 clamps to 0, an earlier map (5) stays, an uncovered cell stays free.
        assert_eq!(bits, [56, 0, 40, 240]);
        let mut bits = vec![240u8; 4];
        floor_by_prior(&mut bits, &raster, Floor::plain(0));
        assert_eq!(bits, [80, 16, 160, 240]);
        // A short raster floors nothing rather than panicking.
        let mut bits = vec![240u8; 4];
        floor_by_prior(&mut bits, &raster[..10], Floor::plain(0));
        assert_eq!(bits, [240; 4]);
    }

    #[test]
    fn caps_floor_as_the_kernel_floors() {
        use rand::{rngs::SmallRng, Rng, SeedableRng};
        let mut rng = SmallRng::seed_from_u64(7);
        for _ in 0..20 {
            let mut raster = vec![0i8; COUNT * CELLS];
            for v in &mut raster[eomap::channel::DRIVABLE * CELLS..(eomap::channel::DRIVABLE + 1) * CELLS] {
                *v = if rng.random_bool(0.7) { 127 } else { 0 };
            }
            for v in &mut raster[PRIOR * CELLS..(PRIOR + 1) * CELLS] {
                *v = if rng.random_bool(0.2) {
                    prior_value(rng.random_range(0..30))
                } else {
                    0
                };
            }
            let map: Vec<u8> = (0..CELLS).map(|_| rng.random_range(0..=FREE)).collect();
            for dilation in FLOOR_DILATIONS {
                let caps = floor_caps(&raster, dilation);
                for steps in [0, 1, 4, 30] {
                    let (mut by_caps, mut by_kernel) = (map.clone(), map.clone());
                    floor_by_caps(&mut by_caps, &caps, steps);
                    floor_by_prior(&mut by_kernel, &raster, Floor { steps, dilation });
                    assert_eq!(by_caps, by_kernel, "dilation {dilation}, steps {steps}");
                }
            }
        }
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
}
