//! The rasterizer: a [`Scene`] in the ego frame becomes the 8-channel int8
//! input of the network.
//!
//! Host tools draw training inputs *and* ground truth with the coverage
//! functions of this module, so the firmware, the training data and the
//! metrics agree on which cells a box or a polygon covers:
//!
//! - an agent box covers every cell it overlaps ([`box_cells`], a separating-axis
//!   test), so small or thin agents never fall between cell centres;
//! - map polygons and lane corridors cover the cells whose centre is inside
//!   them ([`polygon_cells`], [`lane_cells`]).
//!
//! All maths is `f32` through `micromath`, the same code on the host and on
//! the Cortex-M7, so rasters are bit-exact across targets. Its functions are
//! called by path (`F32Ext::sin(x)`), never as methods: with the `std`
//! feature on, a method call would silently pick std's (different) `sin`.

use crate::geometry::{
    cell_centre, col_of, in_region, index_span, row_of, Point, CELLS, CELL_M, FRAMES, FRAME_INTENSITY, FRAME_STEPS_AGO,
    GRID, T,
};
use crate::kinematics::{Kinematics, Model};
use crate::scene::{AgentClass, Lane, Pose, Scene};
use crate::Error;
use micromath::F32Ext;

/// Input channels of the raster, in this order.
pub mod channel {
    /// Drivable area: 127 inside, 0 outside.
    pub const DRIVABLE: usize = 0;
    /// cos(lane heading - ego heading) x 127, 0 off-lane.
    pub const LANE_COS: usize = 1;
    /// sin(lane heading - ego heading) x 127, 0 off-lane.
    pub const LANE_SIN: usize = 2;
    /// Crosswalks: 127 / 0.
    pub const CROSSWALK: usize = 3;
    /// Vehicle history boxes with fade.
    pub const VEHICLES: usize = 4;
    /// Pedestrian and cyclist history boxes with fade.
    pub const VULNERABLE: usize = 5;
    /// The ego's own history boxes with fade.
    pub const EGO: usize = 6;
    /// Physics prior: the earliest step `k` at which the constant magnitude of
    /// acceleration and yaw rate rollout of a seen agent covers the cell, as
    /// `round(127·(T − k)/T)` (127 = occupied now), 0 where none does.
    pub const PRIOR: usize = 7;
    /// Number of channels.
    pub const COUNT: usize = 8;
}

/// Value of a filled map cell.
pub const FULL: i8 = 127;

/// The network input: `[channel::COUNT][GRID][GRID]` int8, channel-major.
// `repr(transparent)`: the layout is the byte array, so C callers (`eomap-ffi`) can own the storage.
#[derive(Clone, PartialEq, Eq)]
#[repr(transparent)]
pub struct Raster {
    data: [i8; channel::COUNT * CELLS],
}

impl Default for Raster {
    fn default() -> Self {
        Self::new()
    }
}

impl core::fmt::Debug for Raster {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "Raster {{ digest: {:08x} }}", self.digest())
    }
}

impl Raster {
    /// An all-zero raster (`const`, so firmware can keep one in a `static`).
    pub const fn new() -> Self {
        Self {
            data: [0; channel::COUNT * CELLS],
        }
    }

    /// A raster from `channel::COUNT * CELLS` values, channel-major; `None` on a wrong length.
    pub fn from_slice(values: &[i8]) -> Option<Self> {
        let data = values.try_into().ok()?;
        Some(Self { data })
    }

    /// All values, channel-major.
    pub fn as_slice(&self) -> &[i8] {
        &self.data
    }

    /// The values channels-last (`[row][col][channel]`, the network's
    /// activation layout) into `out`; `Error::Shape` unless `out` has room
    /// for exactly all of them.
    pub fn write_channels_last(&self, out: &mut [i8]) -> Result<(), crate::Error> {
        if out.len() != self.data.len() {
            return Err(crate::Error::Shape);
        }
        for (cell, pixel) in out.chunks_exact_mut(channel::COUNT).enumerate() {
            for (c, v) in pixel.iter_mut().enumerate() {
                *v = self.data.get(c * CELLS + cell).copied().unwrap_or(0);
            }
        }
        Ok(())
    }

    /// One channel plane, row-major (empty if `channel` is out of range).
    pub fn plane(&self, channel: usize) -> &[i8] {
        self.data.get(channel * CELLS..(channel + 1) * CELLS).unwrap_or(&[])
    }

    /// Value at `(channel, row, col)`, or `None` outside.
    pub fn get(&self, channel: usize, row: usize, col: usize) -> Option<i8> {
        (row < GRID && col < GRID)
            .then(|| self.plane(channel).get(row * GRID + col).copied())
            .flatten()
    }

    /// CRC-32 of the values: what firmware prints and host tests compare.
    pub fn digest(&self) -> u32 {
        crate::blob::crc32(self.data.iter().map(|&v| v as u8))
    }

    /// Whether cell `index` is occupied now by what the raster itself shows:
    /// outside the drivable area, or under a seen agent's present box (prior
    /// value 127). Ground truth is 0 there by definition, so the model's
    /// output is set to 0 there too ([`crate::Model::predict`]).
    pub fn known_occupied(&self, index: usize) -> bool {
        let at = |channel: usize| self.plane(channel).get(index).copied().unwrap_or(0);
        at(channel::DRIVABLE) <= 0 || at(channel::PRIOR) == FULL
    }

    fn plane_mut(&mut self, channel: usize) -> &mut [i8] {
        self.data
            .get_mut(channel * CELLS..(channel + 1) * CELLS)
            .unwrap_or(&mut [])
    }

    /// Draws `scene` into this raster, replacing what was there.
    ///
    /// Fails before drawing anything when the scene does not validate
    /// ([`Scene::validate`]): the raster is then left as it was.
    pub fn draw(&mut self, scene: &Scene) -> Result<(), Error> {
        scene.validate()?;
        self.data.fill(0);

        let drivable = self.plane_mut(channel::DRIVABLE);
        for polygon in &scene.drivable {
            polygon_cells(&polygon.points, |i| set(drivable, i, FULL));
        }
        for lane in &scene.lanes {
            lane_cells(lane, |i, _, _| set(drivable, i, FULL));
        }
        for lane in &scene.lanes {
            lane_cells(lane, |i, cos, sin| {
                set(self.plane_mut(channel::LANE_COS), i, unit_to_i8(cos));
                set(self.plane_mut(channel::LANE_SIN), i, unit_to_i8(sin));
            });
        }
        let crosswalk = self.plane_mut(channel::CROSSWALK);
        for polygon in &scene.crosswalks {
            polygon_cells(&polygon.points, |i| set(crosswalk, i, FULL));
        }

        // Oldest frame first, so newer boxes are drawn over older ones.
        for (&steps_ago, &intensity) in FRAME_STEPS_AGO.iter().zip(&FRAME_INTENSITY) {
            for agent in &scene.agents {
                let plane = match agent.class {
                    AgentClass::Vehicle => channel::VEHICLES,
                    AgentClass::Pedestrian | AgentClass::Cyclist => channel::VULNERABLE,
                };
                if let Some(pose) = agent.pose_ago(steps_ago).filter(|p| in_region(p.centre())) {
                    let plane = self.plane_mut(plane);
                    box_cells(pose, agent.length, agent.width, |i| set(plane, i, intensity));
                }
            }
            if let Some(pose) = scene.ego.pose_ago(steps_ago) {
                let plane = self.plane_mut(channel::EGO);
                box_cells(pose, scene.ego.length, scene.ego.width, |i| set(plane, i, intensity));
            }
        }
        debug_assert_eq!(FRAMES, FRAME_STEPS_AGO.len());

        // The prior: where the seen agents go if they keep their motion. The
        // network then spends its capacity on what physics cannot know
        // (unseen vehicles, intent) instead of relearning extrapolation.
        let prior = self.plane_mut(channel::PRIOR);
        for agent in scene.agents.iter().filter(|a| is_seen(a)) {
            let Some(now) = agent.pose_ago(0) else { continue };
            let motion = Kinematics::from_poses(Some(now), agent.pose_ago(5), agent.pose_ago(10));
            motion.rollout(PRIOR_MODEL, now, |k, pose| {
                let value = prior_value(k);
                box_cells(pose, agent.length, agent.width, |i| {
                    if let Some(v) = prior.get_mut(i) {
                        *v = (*v).max(value);
                    }
                });
            });
        }
        Ok(())
    }
}

/// The physics model of the prior channel: the best baseline on our data (MR).
pub const PRIOR_MODEL: Model = Model::Cm;

/// The prior channel's value for step `k`: `round(127·(T − k)/T)`.
pub const fn prior_value(k: usize) -> i8 {
    let left = T.saturating_sub(k);
    ((left * FULL as usize + T / 2) / T) as i8
}

/// A track drawn in at least one history frame: the network has seen it.
fn is_seen(agent: &crate::scene::Track) -> bool {
    FRAME_STEPS_AGO
        .iter()
        .any(|&ago| agent.pose_ago(ago).is_some_and(|p| in_region(p.centre())))
}

fn set(plane: &mut [i8], index: usize, value: i8) {
    if let Some(v) = plane.get_mut(index) {
        *v = value;
    }
}

/// A unit-range value as int8 (`round(v·127)`), clamped.
fn unit_to_i8(v: f32) -> i8 {
    F32Ext::round(v * 127.0).clamp(-127.0, 127.0) as i8
}

/// Calls `f(index)` for every cell an oriented box overlaps (separating axes).
///
/// The box is centred on `pose` with `length` along the heading and `width`
/// across. Touching a cell only along its border does not count.
pub fn box_cells(pose: Pose, length: f32, width: f32, mut f: impl FnMut(usize)) {
    let (sin, cos) = (F32Ext::sin(pose.heading), F32Ext::cos(pose.heading));
    let (abs_sin, abs_cos) = (sin.abs(), cos.abs());
    let (half_l, half_w) = (0.5 * length, 0.5 * width);
    let half_cell = 0.5 * CELL_M;
    // Half extents of the box along the ego axes.
    let reach_x = half_l * abs_cos + half_w * abs_sin;
    let reach_y = half_l * abs_sin + half_w * abs_cos;
    // Half extent of a cell along the box axes.
    let cell_reach = half_cell * (abs_cos + abs_sin);

    let rows = index_span(row_of(pose.x + reach_x), row_of(pose.x - reach_x));
    let cols = index_span(col_of(pose.y + reach_y), col_of(pose.y - reach_y));
    let (Some((r0, r1)), Some((c0, c1))) = (rows, cols) else {
        return;
    };
    for row in r0..=r1 {
        for col in c0..=c1 {
            let centre = cell_centre(row, col);
            let (dx, dy) = (centre.x - pose.x, centre.y - pose.y);
            let separated = dx.abs() >= reach_x + half_cell
                || dy.abs() >= reach_y + half_cell
                || (dx * cos + dy * sin).abs() >= half_l + cell_reach
                || (dy * cos - dx * sin).abs() >= half_w + cell_reach;
            if !separated {
                f(row * GRID + col);
            }
        }
    }
}

/// Calls `f(index)` for every cell whose centre is inside the polygon (even-odd rule).
pub fn polygon_cells(points: &[Point], mut f: impl FnMut(usize)) {
    let Some(first) = points.first() else {
        return;
    };
    let (mut lo, mut hi) = (*first, *first);
    for p in points {
        lo = Point::new(lo.x.min(p.x), lo.y.min(p.y));
        hi = Point::new(hi.x.max(p.x), hi.y.max(p.y));
    }
    let rows = index_span(row_of(hi.x) - 0.5, row_of(lo.x) - 0.5 + 1.0);
    let cols = index_span(col_of(hi.y) - 0.5, col_of(lo.y) - 0.5 + 1.0);
    let (Some((r0, r1)), Some((c0, c1))) = (rows, cols) else {
        return;
    };
    for row in r0..=r1 {
        for col in c0..=c1 {
            if contains(points, cell_centre(row, col)) {
                f(row * GRID + col);
            }
        }
    }
}

/// Even-odd point-in-polygon test (a ray towards +y).
pub fn contains(points: &[Point], p: Point) -> bool {
    let mut inside = false;
    let mut prev = match points.last() {
        Some(&last) => last,
        None => return false,
    };
    for &cur in points {
        if (cur.x > p.x) != (prev.x > p.x) {
            let y_cross = prev.y + (p.x - prev.x) * (cur.y - prev.y) / (cur.x - prev.x);
            if p.y < y_cross {
                inside = !inside;
            }
        }
        prev = cur;
    }
    inside
}

/// Calls `f(index, cos, sin)` for every cell whose centre lies within half the
/// lane width of a centre-line segment, with the direction of travel of that
/// segment relative to the ego heading.
pub fn lane_cells(lane: &Lane, mut f: impl FnMut(usize, f32, f32)) {
    let half_width = 0.5 * lane.width;
    for pair in lane.centre.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        let length_sq = dx * dx + dy * dy;
        if length_sq <= 0.0 || !length_sq.is_finite() {
            continue;
        }
        let length = crate::geometry::sqrt(length_sq);
        let (cos, sin) = (dx / length, dy / length);
        let rows = index_span(
            row_of(a.x.max(b.x) + half_width) - 0.5,
            row_of(a.x.min(b.x) - half_width) + 0.5,
        );
        let cols = index_span(
            col_of(a.y.max(b.y) + half_width) - 0.5,
            col_of(a.y.min(b.y) - half_width) + 0.5,
        );
        let (Some((r0, r1)), Some((c0, c1))) = (rows, cols) else {
            continue;
        };
        for row in r0..=r1 {
            for col in c0..=c1 {
                let c = cell_centre(row, col);
                let (px, py) = (c.x - a.x, c.y - a.y);
                let along = (px * dx + py * dy) / length_sq;
                let t = along.clamp(0.0, 1.0);
                let (ex, ey) = (px - t * dx, py - t * dy);
                if ex * ex + ey * ey <= half_width * half_width {
                    f(row * GRID + col, cos, sin);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{cell_of, HISTORY_LEN};
    use crate::scene::{Polygon, Track};

    #[test]
    fn prior_marks_where_a_moving_car_goes_and_when() {
        // A car at 10 m/s along +x, now at x = 0, y = 10: one metre per step.
        let mut scene = ego_scene();
        let mut car = Track::new(AgentClass::Vehicle, 4.0, 2.0);
        for k in 0..HISTORY_LEN {
            car.push(Some(Pose::new(k as f32 - (HISTORY_LEN - 1) as f32, 10.0, 0.0)));
        }
        scene.push_agent(car).unwrap();
        // A parked car seen only outside the region: never in the prior.
        let mut outside = Track::new(AgentClass::Vehicle, 4.0, 2.0);
        for _ in 0..HISTORY_LEN {
            outside.push(Some(Pose::new(60.0, 0.0, 0.0)));
        }
        scene.push_agent(outside).unwrap();
        let mut raster = Raster::new();
        raster.draw(&scene).unwrap();
        let prior = |x: f32, y: f32| raster.plane(channel::PRIOR)[cell_of(Point::new(x, y)).unwrap().index()];
        assert_eq!(prior(0.0, 10.0), FULL);
        // The front (x + 2) reaches x = 12 at k = 10: value round(127·20/30) = 85, within a step.
        let v = prior(12.0, 10.0);
        assert!((prior_value(11)..=prior_value(9)).contains(&v), "{v}");
        assert!(prior(12.0, 10.0) > prior(20.0, 10.0));
        assert_eq!(prior(12.0, -10.0), 0);
        assert_eq!(prior(39.0, 0.0), 0);
        assert_eq!((prior_value(0), prior_value(T - 1), prior_value(T)), (127, 4, 0));
        // The present box is known occupied, even on a map without drivable area.
        let here = cell_of(Point::new(0.0, 10.0)).unwrap().index();
        let ahead = cell_of(Point::new(12.0, 10.0)).unwrap().index();
        assert!(raster.known_occupied(here) && raster.known_occupied(ahead));
    }

    fn ego_scene() -> Scene {
        let mut scene = Scene::new(4.5, 1.9);
        for _ in 0..HISTORY_LEN {
            scene.ego.push(Some(Pose::new(0.0, 0.0, 0.0)));
        }
        scene
    }

    fn count(raster: &Raster, ch: usize) -> usize {
        raster.plane(ch).iter().filter(|&&v| v != 0).count()
    }

    #[test]
    fn thin_agent_between_centres_is_still_drawn() {
        let mut hits = 0;
        // 0.1 m wide, sitting exactly on a cell border line.
        box_cells(Pose::new(10.0, 0.0, 0.0), 0.1, 0.1, |_| hits += 1);
        assert!(hits >= 1);
    }

    #[test]
    fn box_covers_its_centre_cell_and_not_far_cells() {
        let pose = Pose::new(12.3, -4.1, 0.7);
        let centre = cell_of(pose.centre()).unwrap().index();
        let mut cells = heapless::Vec::<usize, 256>::new();
        box_cells(pose, 4.0, 2.0, |i| cells.push(i).unwrap());
        assert!(cells.contains(&centre));
        for &i in &cells {
            let c = cell_centre(i / GRID, i % GRID);
            let d = ((c.x - pose.x).powi(2) + (c.y - pose.y).powi(2)).sqrt();
            assert!(d < 2.3 + CELL_M, "cell {i} at {d} m");
        }
    }

    #[test]
    fn ego_fade_puts_present_on_top() {
        let mut scene = Scene::new(4.5, 1.9);
        for step in 0..HISTORY_LEN {
            // Driving forward at 10 m/s: 20 steps ago it was 20 m behind.
            let x = -((HISTORY_LEN - 1 - step) as f32);
            scene.ego.push(Some(Pose::new(x, 0.0, 0.0)));
        }
        let mut raster = Raster::new();
        raster.draw(&scene).unwrap();
        let present = cell_of(Point::new(0.0, 0.5)).unwrap();
        let behind = cell_of(Point::new(-10.0 + 0.4, 0.5)).unwrap();
        assert_eq!(
            raster.get(channel::EGO, present.row as usize, present.col as usize),
            Some(127)
        );
        assert_eq!(
            raster.get(channel::EGO, behind.row as usize, behind.col as usize),
            Some(89)
        );
    }

    #[test]
    fn lane_heading_and_drivable() {
        let mut scene = ego_scene();
        // A lane running to the left (+y): cos 0, sin 1.
        scene
            .push_lane(Lane::new(&[Point::new(20.0, -25.0), Point::new(20.0, 25.0)], 3.5).unwrap())
            .unwrap();
        let mut raster = Raster::new();
        raster.draw(&scene).unwrap();
        let cell = cell_of(Point::new(20.0, 0.0)).unwrap();
        let (r, c) = (cell.row as usize, cell.col as usize);
        assert_eq!(raster.get(channel::DRIVABLE, r, c), Some(127));
        assert_eq!(raster.get(channel::LANE_COS, r, c), Some(0));
        assert_eq!(raster.get(channel::LANE_SIN, r, c), Some(127));
        // 3.5 m wide: 4 or 5 rows of 0.78 m, all 64 columns.
        let rows = count(&raster, channel::DRIVABLE) / GRID;
        assert!((4..=5).contains(&rows), "{rows}");
    }

    #[test]
    fn bad_inputs_are_errors_and_leave_the_raster() {
        let mut raster = Raster::new();
        raster.draw(&ego_scene()).unwrap();
        let before = raster.clone();

        let mut scene = ego_scene();
        scene
            .push_crosswalk(Polygon::new(&[Point::new(0.0, 0.0), Point::new(1.0, 1.0)]).unwrap())
            .unwrap();
        assert_eq!(raster.draw(&scene), Err(Error::DegenerateShape));

        let mut scene = ego_scene();
        let mut track = Track::new(AgentClass::Vehicle, 4.0, 2.0);
        track.push(Some(Pose::new(f32::NAN, 0.0, 0.0)));
        scene.push_agent(track).unwrap();
        assert_eq!(raster.draw(&scene), Err(Error::NonFinite));

        let mut scene = ego_scene();
        scene.push_agent(Track::new(AgentClass::Vehicle, 4.0, 2.0)).unwrap();
        assert_eq!(raster.draw(&scene), Err(Error::ShortHistory));

        let mut scene = Scene::new(4.5, 1.9);
        scene.ego.push(Some(Pose::default()));
        assert_eq!(raster.draw(&scene), Err(Error::ShortHistory));

        let points = [Point::new(0.0, 0.0); crate::scene::MAX_LANE_POINTS + 1];
        assert_eq!(Lane::new(&points, 3.0).err(), Some(Error::Capacity));
        assert_eq!(raster, before);
    }

    #[test]
    fn agents_outside_the_region_are_not_drawn() {
        let mut scene = ego_scene();
        let mut track = Track::new(AgentClass::Vehicle, 4.0, 2.0);
        // Centre 1 m beyond the front edge: its rear overlaps the region but it is not drawn.
        track.push(Some(Pose::new(41.0, 0.0, 0.0)));
        scene.push_agent(track).unwrap();
        let mut raster = Raster::new();
        raster.draw(&scene).unwrap();
        assert_eq!(count(&raster, channel::VEHICLES), 0);
    }
}
