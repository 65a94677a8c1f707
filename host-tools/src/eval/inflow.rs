//! The lane-inflow rule `ci`: CM for the seen agents, and for the unseen
//! ones the earliest a vehicle just outside the region could arrive along
//! its lane (the paper's "handcrafted unseen protocol", made exact).
//!
//! For every drivable cell on a lane, `u` is the length of the path
//! upstream (against the raster's lane direction, following it from cell to
//! cell, keeping the last direction across drivable cells off the lanes)
//! from the cell centre to where it leaves the region; none if the path
//! leaves the drivable area first, or runs longer than [`MAX_PATH_M`]. The
//! map is `min(CM, u / v_in)` in steps, rounded down to `U5F3` (early, never
//! late), 0 on known-occupied cells. The rule reads only the raster and the
//! seen agents' kinematics, so it could run on the device too.

use crate::data::shard::Shard;
use crate::eval::baselines::{self, Baseline};
use crate::eval::methods::Method;
use anyhow::Result;
use eomap::channel;
use eomap::geometry::{CELLS, CELL_M, DT, GRID, T};
use eomap::kinematics::Model;

/// The physics model `ci` builds on.
pub const BASE: Baseline = Model::Cm;

/// `v_in` when none is given, m/s: [`calibrate_v_in`] on the calibration
/// set (`simulate --scenes 12 --seed 2`; `host-tools/tests/inflow.rs` holds
/// the two equal).
pub const DEFAULT_V_IN: f32 = 12.0;

/// Share of moving seen vehicles at most as fast as the calibrated `v_in`.
pub const V_IN_QUANTILE: f64 = 0.9;

/// `v_in` from data: the [`V_IN_QUANTILE`] quantile of the speed of the
/// seen, moving (over 0.5 m/s) vehicles at the present step of every
/// sample, rounded to 0.5 m/s: a vehicle about to enter is assumed as fast
/// as most traffic already in the region. `None` with no moving vehicle.
pub fn calibrate_v_in(data: &Shard) -> Option<f32> {
    use crate::data::world::Class;
    let mut speeds: Vec<f32> = (0..data.len())
        .flat_map(|i| data.agents(i))
        .filter(|a| a.class == Class::Vehicle)
        .map(|a| baselines::kinematics(&a).speed)
        .filter(|&v| v > 0.5 && v.is_finite())
        .collect();
    if speeds.is_empty() {
        return None;
    }
    speeds.sort_by(f32::total_cmp);
    let at = ((speeds.len() - 1) as f64 * V_IN_QUANTILE).round() as usize;
    Some((speeds[at] * 2.0).round() / 2.0)
}

/// Longest upstream path followed, metres: beyond, the cell gets no inflow time.
pub const MAX_PATH_M: f32 = 150.0;

/// Step of the upstream march, cells.
const STEP_CELLS: f32 = 0.25;

/// The upstream path length from every cell to the region's edge, metres
/// (`None`: not on a lane, or the path leaves the drivable area first).
pub fn upstream_distances(input: &[i8]) -> Vec<Option<f32>> {
    let plane = |c: usize| input.get(c * CELLS..(c + 1) * CELLS).unwrap_or(&[]);
    let (drivable, cos, sin) = (
        plane(channel::DRIVABLE),
        plane(channel::LANE_COS),
        plane(channel::LANE_SIN),
    );
    let at = |p: &[i8], cell: usize| p.get(cell).copied().unwrap_or(0);
    // The direction of travel in grid units (row grows against x, col against y);
    // `None` off the lanes.
    let direction = |cell: usize| -> Option<(f32, f32)> {
        let (c, s) = (at(cos, cell) as f32, at(sin, cell) as f32);
        let norm = (c * c + s * s).sqrt();
        (norm > 0.0).then(|| (-c / norm, -s / norm))
    };
    (0..CELLS)
        .map(|start| {
            if at(drivable, start) <= 0 {
                return None;
            }
            let (mut dir_r, mut dir_c) = direction(start)?;
            let (mut r, mut c) = ((start / GRID) as f32 + 0.5, (start % GRID) as f32 + 0.5);
            let mut travelled = 0.0f32;
            while travelled * CELL_M <= MAX_PATH_M {
                // Upstream: against the direction of travel.
                let (nr, nc) = (r - STEP_CELLS * dir_r, c - STEP_CELLS * dir_c);
                let outside = |v: f32| !(0.0..GRID as f32).contains(&v);
                if outside(nr) || outside(nc) {
                    // The exact crossing of the grid's border on this step.
                    let to_border = |p: f32, d: f32| {
                        if d > 0.0 {
                            p / d
                        } else if d < 0.0 {
                            (p - GRID as f32) / d
                        } else {
                            f32::INFINITY
                        }
                    };
                    let t = to_border(r, dir_r).min(to_border(c, dir_c)).clamp(0.0, STEP_CELLS);
                    return Some((travelled + t) * CELL_M);
                }
                (r, c) = (nr, nc);
                travelled += STEP_CELLS;
                let cell = r as usize * GRID + c as usize;
                if at(drivable, cell) <= 0 {
                    return None;
                }
                if let Some(d) = direction(cell) {
                    (dir_r, dir_c) = d;
                }
            }
            None
        })
        .collect()
}

/// The `ci` map (U5F3 bits): `min(base, u / v_in)`, 0 where `base` is 0.
pub fn predict(base_bits: &[u8], distances: &[Option<f32>], v_in: f32) -> Vec<u8> {
    base_bits
        .iter()
        .zip(distances)
        .map(|(&b, d)| match d {
            Some(metres) if b > 0 => {
                let steps = metres / (v_in * DT);
                let bits = (8.0 * steps).floor().clamp(0.0, (T * 8) as f32) as u8;
                b.min(bits.max(1))
            }
            _ => b,
        })
        .collect()
}

/// What `ci` starts from for sample `i`: [`BASE`]'s map with the
/// known-occupied cells 0, as the learned models have them.
pub fn base_map(data: &Shard, i: usize) -> Vec<u8> {
    let mut base = baselines::predict(BASE, &data.agents(i), &data.drivable(i));
    for (b, decided) in base.iter_mut().zip(data.decided(i)) {
        if !decided {
            *b = 0;
        }
    }
    base
}

/// `ci` as a [`Method`].
pub struct InflowMethod {
    /// Speed of a vehicle entering the region, m/s.
    pub v_in: f32,
}

impl Method for InflowMethod {
    fn name(&self) -> &str {
        "ci"
    }
    fn predict(&self, data: &Shard, i: usize) -> Result<Vec<u8>> {
        Ok(predict(
            &base_map(data, i),
            &upstream_distances(data.input(i)),
            self.v_in,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eomap::geometry::{cell_centre, cell_of, Point, AHEAD_M, HISTORY_LEN};
    use eomap::scene::{Lane, Pose};
    use eomap::{Raster, Scene};

    fn raster_with(lanes: &[Lane]) -> Raster {
        let mut scene = Scene::new(4.5, 1.9);
        for _ in 0..HISTORY_LEN {
            scene.ego.push(Some(Pose::new(0.0, 0.0, 0.0)));
        }
        for lane in lanes {
            scene.push_lane(lane.clone()).unwrap();
        }
        let mut raster = Raster::new();
        raster.draw(&scene).unwrap();
        raster
    }

    /// A straight lane whose traffic comes towards the ego from the front
    /// edge: the cell about 20 m from that edge is 20 m upstream of it, and
    /// at 10 m/s a vehicle could be there in 2 s.
    #[test]
    fn a_cell_20_m_down_a_straight_lane_gets_2_s_at_10_m_s() {
        let lane = Lane::new(&[Point::new(45.0, 5.0), Point::new(-15.0, 5.0)], 3.5).unwrap();
        let raster = raster_with(&[lane]);
        let distances = upstream_distances(raster.as_slice());
        let cell = cell_of(Point::new(AHEAD_M - 20.0, 5.0)).unwrap();
        let centre = cell_centre(cell.row as usize, cell.col as usize);
        let d = distances[cell.index()].expect("on the lane, drivable to the edge");
        assert!((d - (AHEAD_M - centre.x)).abs() < 1e-3, "{d} m");
        let base = vec![(T * 8) as u8; CELLS];
        let bits = predict(&base, &distances, 10.0)[cell.index()];
        assert!((bits as f32 / 8.0 * DT - 2.0).abs() <= 0.0125 + 0.001, "{bits} codes");
        // Off the lane: no inflow time, the base map stays.
        let off = cell_of(Point::new(20.0, -15.0)).unwrap().index();
        assert_eq!(distances[off], None);
        assert_eq!(predict(&base, &distances, 10.0)[off], (T * 8) as u8);
    }

    /// A lane that ends inside the region (a dead end seen from upstream)
    /// brings nobody: the path leaves the drivable area before the edge.
    #[test]
    fn a_path_that_leaves_the_road_first_gets_no_inflow() {
        let lane = Lane::new(&[Point::new(20.0, -5.0), Point::new(0.0, -5.0)], 3.5).unwrap();
        let raster = raster_with(&[lane]);
        let distances = upstream_distances(raster.as_slice());
        let cell = cell_of(Point::new(5.0, -5.0)).unwrap().index();
        assert_eq!(distances[cell], None);
    }
}
