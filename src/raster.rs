//! The rasterizer: a [`Scene`] in the ego frame becomes the 8-channel int8
//! input of the network.
//!
//! Which cells a shape covers is [`crate::coverage`]'s; what each channel
//! means is [`crate::channel`]'s.
//!
//! All maths is `f32` through `micromath`, the same code on the host and on
//! the Cortex-M7, so rasters are bit-exact across targets. Its functions are
//! called by path (`F32Ext::sin(x)`), never as methods: with the `std`
//! feature on, a method call would silently pick std's (different) `sin`.

use crate::channel::{self, prior_value, FULL};
use crate::coverage::{box_cells, lane_cells, polygon_cells};
use crate::error::Error;
use crate::geometry::{in_region, CELLS, FRAMES, FRAME_INTENSITY, FRAME_STEPS_AGO, GRID};
use crate::kinematics::{Kinematics, Model};
use crate::scene::{AgentClass, Scene};
use micromath::F32Ext;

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
    /// activation layout, one `i16` per value) into `out`; `Error::Shape`
    /// unless `out` has room for exactly all of them.
    pub fn write_channels_last(&self, out: &mut [i16]) -> Result<(), crate::error::Error> {
        if out.len() != self.data.len() {
            return Err(crate::error::Error::Shape);
        }
        for (cell, pixel) in out.chunks_exact_mut(channel::COUNT).enumerate() {
            for (c, v) in pixel.iter_mut().enumerate() {
                *v = self.data.get(c * CELLS + cell).map_or(0, |&v| v as i16);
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
        crate::crc::crc32(self.data.iter().map(|&v| v as u8))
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
            lane_cells(&lane.centre, lane.width, |i, _, _| set(drivable, i, FULL));
        }
        for lane in &scene.lanes {
            lane_cells(&lane.centre, lane.width, |i, cos, sin| {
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
        for agent in scene.agents.iter().filter(|a| a.is_seen()) {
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

fn set(plane: &mut [i8], index: usize, value: i8) {
    if let Some(v) = plane.get_mut(index) {
        *v = value;
    }
}

/// A unit-range value as int8 (`round(v·127)`), clamped.
fn unit_to_i8(v: f32) -> i8 {
    F32Ext::round(v * 127.0).clamp(-127.0, 127.0) as i8
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{cell_of, Point, Pose, HISTORY_LEN, T};
    use crate::scene::{Lane, Polygon, Track};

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
        // The channel's value gives its step back exactly.
        assert!((0..T).all(|k| channel::prior_step(prior_value(k)) == Some(k)));
        assert_eq!(
            (channel::prior_step(0), channel::prior_step(5), channel::prior_step(-3)),
            (None, None, None)
        );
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
