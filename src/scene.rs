//! What the car knows, in the ego frame: its map and the tracks around it.
//!
//! Every list is a `heapless` container with a capacity fixed at compile
//! time, so a whole [`Scene`] can live in a `static`. Builders return
//! [`Error::Capacity`] instead of growing; [`Scene::validate`] checks the
//! numbers (finite, non-degenerate) before anything is drawn.

pub mod wire;

use crate::error::Error;
/// Poses are geometry; scenes are made of them.
pub use crate::geometry::Pose;
use crate::geometry::{in_region, Point, FRAME_STEPS_AGO, HISTORY_LEN};
use heapless::Vec;

/// Most lanes a scene holds.
pub const MAX_LANES: usize = 96;
/// Most points of one lane centre line.
pub const MAX_LANE_POINTS: usize = 24;
/// Most crosswalk polygons.
pub const MAX_CROSSWALKS: usize = 16;
/// Most drivable-area polygons.
pub const MAX_DRIVABLE: usize = 16;
/// Most vertices of one polygon.
pub const MAX_POLYGON_POINTS: usize = 16;
/// Most agent tracks (the ego not counted).
pub const MAX_AGENTS: usize = 64;

/// What kind of road user a track is: it decides the raster channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum AgentClass {
    /// Cars, vans, trucks, buses: channel 4.
    Vehicle,
    /// Channel 5.
    Pedestrian,
    /// Channel 5.
    Cyclist,
}

/// One road user's recent past at 10 Hz: `None` where it was not observed.
///
/// The ring holds the last [`HISTORY_LEN`] steps, the newest being the
/// present. Pushing a new step drops the oldest, so firmware can keep one
/// `Track` per tracked object and push each perception frame.
#[derive(Clone, Debug)]
pub struct Track {
    /// Raster channel the track is drawn into.
    pub class: AgentClass,
    /// Box length along the heading, metres.
    pub length: f32,
    /// Box width across the heading, metres.
    pub width: f32,
    history: History,
}

/// A fixed ring of the last [`HISTORY_LEN`] steps, newest last. Hand-rolled
/// over `get`/`get_mut` (not `heapless::HistoryBuf`) so that no bounds check
/// can panic in firmware.
#[derive(Clone, Debug)]
struct History {
    steps: [Option<Pose>; HISTORY_LEN],
    /// Index the next step is written to.
    next: usize,
    len: usize,
}

impl History {
    const fn new() -> Self {
        Self {
            steps: [None; HISTORY_LEN],
            next: 0,
            len: 0,
        }
    }

    fn write(&mut self, step: Option<Pose>) {
        if let Some(slot) = self.steps.get_mut(self.next) {
            *slot = step;
        }
        self.next = if self.next + 1 >= HISTORY_LEN { 0 } else { self.next + 1 };
        self.len = (self.len + 1).min(HISTORY_LEN);
    }

    /// The step `ago` steps before the newest, if held.
    fn get(&self, ago: usize) -> Option<Option<Pose>> {
        if ago >= self.len {
            return None;
        }
        // newest is at next - 1; walk back `ago` steps, modulo the ring.
        let back = ago + 1;
        let index = if back <= self.next {
            self.next - back
        } else {
            self.next + HISTORY_LEN - back
        };
        self.steps.get(index).copied()
    }

    fn iter(&self) -> impl Iterator<Item = Option<Pose>> + '_ {
        (0..self.len).rev().filter_map(|ago| self.get(ago))
    }
}

impl Track {
    /// An empty track of a box `length` x `width`.
    pub const fn new(class: AgentClass, length: f32, width: f32) -> Self {
        Self {
            class,
            length,
            width,
            history: History::new(),
        }
    }

    /// Appends the newest step (`None`: not observed at this step).
    pub fn push(&mut self, pose: Option<Pose>) {
        self.history.write(pose);
    }

    /// Steps held, at most [`HISTORY_LEN`].
    pub fn len(&self) -> usize {
        self.history.len
    }

    /// No step held yet.
    pub fn is_empty(&self) -> bool {
        self.history.len == 0
    }

    /// The pose `steps_ago` steps before the present, if held and observed.
    pub fn pose_ago(&self, steps_ago: usize) -> Option<Pose> {
        self.history.get(steps_ago).flatten()
    }

    /// Whether the network sees this track: its centre is in the region in
    /// at least one history frame the raster draws. The prior channel is
    /// drawn for these tracks only, and the host's unseen mask is the
    /// future of every other vehicle, so the two mean the same "seen".
    pub fn is_seen(&self) -> bool {
        FRAME_STEPS_AGO
            .iter()
            .any(|&ago| self.pose_ago(ago).is_some_and(|p| in_region(p.centre())))
    }

    /// Checks the box, the numbers and that a step is held ([`Scene::validate`] does it for every track).
    pub fn validate(&self) -> Result<(), Error> {
        if !(self.length.is_finite() && self.width.is_finite()) {
            return Err(Error::NonFinite);
        }
        if self.length <= 0.0 || self.width <= 0.0 {
            return Err(Error::DegenerateShape);
        }
        if self.is_empty() {
            return Err(Error::ShortHistory);
        }
        if self.history.iter().flatten().any(|p| !p.is_finite()) {
            return Err(Error::NonFinite);
        }
        Ok(())
    }
}

/// A lane: its centre line in the direction of travel, and its width.
#[derive(Clone, Debug, Default)]
pub struct Lane {
    /// Centre line, in the direction of travel.
    pub centre: Vec<Point, MAX_LANE_POINTS>,
    /// Full width in metres.
    pub width: f32,
}

impl Lane {
    /// A lane from its centre line; [`Error::Capacity`] past [`MAX_LANE_POINTS`].
    pub fn new(points: &[Point], width: f32) -> Result<Self, Error> {
        Ok(Self {
            centre: Vec::from_slice(points).map_err(|_| Error::Capacity)?,
            width,
        })
    }

    /// Checks the numbers and the shape ([`Scene::validate`] does it for every lane).
    pub fn validate(&self) -> Result<(), Error> {
        if !self.width.is_finite() || self.centre.iter().any(|p| !p.is_finite()) {
            return Err(Error::NonFinite);
        }
        let has_length = self.centre.windows(2).any(|w| w[0] != w[1]);
        if self.width <= 0.0 || !has_length {
            return Err(Error::DegenerateShape);
        }
        Ok(())
    }
}

/// A simple polygon (crosswalk or drivable area), vertices in either order.
#[derive(Clone, Debug, Default)]
pub struct Polygon {
    /// Vertices; the last connects back to the first.
    pub points: Vec<Point, MAX_POLYGON_POINTS>,
}

impl Polygon {
    /// A polygon from its vertices; [`Error::Capacity`] past [`MAX_POLYGON_POINTS`].
    pub fn new(points: &[Point]) -> Result<Self, Error> {
        Ok(Self {
            points: Vec::from_slice(points).map_err(|_| Error::Capacity)?,
        })
    }

    /// Twice the signed area (shoelace), positive counter-clockwise.
    pub fn doubled_area(&self) -> f32 {
        let next = self.points.iter().cycle().skip(1);
        self.points.iter().zip(next).map(|(a, b)| a.x * b.y - b.x * a.y).sum()
    }

    /// Checks the numbers and the shape ([`Scene::validate`] does it for every polygon).
    pub fn validate(&self) -> Result<(), Error> {
        if self.points.iter().any(|p| !p.is_finite()) {
            return Err(Error::NonFinite);
        }
        let area = self.doubled_area();
        if self.points.len() < 3 || !area.is_finite() || area.abs() < 1e-4 {
            return Err(Error::DegenerateShape);
        }
        Ok(())
    }
}

/// Everything the rasterizer draws: the map and the tracks, in the ego frame.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Lane corridors: drivable, and their direction of travel.
    pub lanes: Vec<Lane, MAX_LANES>,
    /// Crosswalk polygons.
    pub crosswalks: Vec<Polygon, MAX_CROSSWALKS>,
    /// Drivable polygons beyond the lanes (junction boxes, parking).
    pub drivable: Vec<Polygon, MAX_DRIVABLE>,
    /// Other road users.
    pub agents: Vec<Track, MAX_AGENTS>,
    /// The car itself; its present pose is the frame origin.
    pub ego: Track,
}

impl Scene {
    /// An empty scene around an ego box of `length` x `width`.
    pub const fn new(ego_length: f32, ego_width: f32) -> Self {
        Self {
            lanes: Vec::new(),
            crosswalks: Vec::new(),
            drivable: Vec::new(),
            agents: Vec::new(),
            ego: Track::new(AgentClass::Vehicle, ego_length, ego_width),
        }
    }

    /// Adds a lane, or [`Error::Capacity`].
    pub fn push_lane(&mut self, lane: Lane) -> Result<(), Error> {
        self.lanes.push(lane).map_err(|_| Error::Capacity)
    }

    /// Adds a crosswalk, or [`Error::Capacity`].
    pub fn push_crosswalk(&mut self, polygon: Polygon) -> Result<(), Error> {
        self.crosswalks.push(polygon).map_err(|_| Error::Capacity)
    }

    /// Adds a drivable polygon, or [`Error::Capacity`].
    pub fn push_drivable(&mut self, polygon: Polygon) -> Result<(), Error> {
        self.drivable.push(polygon).map_err(|_| Error::Capacity)
    }

    /// Adds an agent track, or [`Error::Capacity`].
    pub fn push_agent(&mut self, track: Track) -> Result<(), Error> {
        self.agents.push(track).map_err(|_| Error::Capacity)
    }

    /// Checks every number and shape; the rasterizer calls it first.
    ///
    /// The ego must hold its whole history ([`HISTORY_LEN`] observed steps):
    /// the car always knows where it was, and its fade is part of the input.
    pub fn validate(&self) -> Result<(), Error> {
        self.lanes.iter().try_for_each(Lane::validate)?;
        self.crosswalks.iter().try_for_each(Polygon::validate)?;
        self.drivable.iter().try_for_each(Polygon::validate)?;
        self.agents.iter().try_for_each(Track::validate)?;
        self.ego.validate()?;
        let ego_complete = self.ego.len() == HISTORY_LEN && self.ego.history.iter().all(|p| p.is_some());
        if !ego_complete {
            return Err(Error::ShortHistory);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn history_keeps_the_newest_steps_across_wrap_around() {
        let mut t = Track::new(AgentClass::Vehicle, 4.0, 2.0);
        assert_eq!(t.pose_ago(0), None);
        for k in 0..25 {
            t.push(if k == 23 {
                None
            } else {
                Some(Pose::new(k as f32, 0.0, 0.0))
            });
        }
        assert_eq!(t.len(), HISTORY_LEN);
        assert_eq!(t.pose_ago(0), Some(Pose::new(24.0, 0.0, 0.0)));
        assert_eq!(t.pose_ago(1), None, "not observed at that step");
        assert_eq!(t.pose_ago(20), Some(Pose::new(4.0, 0.0, 0.0)));
        assert_eq!(t.pose_ago(21), None, "older than the ring");
    }

    #[test]
    fn polygon_area_is_signed() {
        let square = [
            Point::new(0.0, 0.0),
            Point::new(2.0, 0.0),
            Point::new(2.0, 2.0),
            Point::new(0.0, 2.0),
        ];
        assert_eq!(Polygon::new(&square).unwrap().doubled_area(), 8.0);
        let mut cw = square;
        cw.reverse();
        assert_eq!(Polygon::new(&cw).unwrap().doubled_area(), -8.0);
    }
}
