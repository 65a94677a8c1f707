//! From a world scene at a present time to a training sample: the ego-frame
//! scene the car would know, its raster (the kernel's rasterizer), the
//! ground-truth earliest occupancy map and the unseen mask, exactly as
//! `DESIGN.md` defines them.

use crate::data::world::{Class, State, WorldScene, WorldTrack};
use eomap::channel;
use eomap::coverage::box_cells;
use eomap::geometry::{in_region, wrap_angle, Point, AHEAD_M, BEHIND_M, CELLS, HISTORY_LEN, HISTORY_STEPS, SIDE_M, T};
use eomap::scene::{
    Lane, Polygon, Pose, Track, MAX_AGENTS, MAX_CROSSWALKS, MAX_DRIVABLE, MAX_LANES, MAX_LANE_POINTS,
    MAX_POLYGON_POINTS,
};
use eomap::{Raster, Scene};

/// Kinematic state of a seen agent, for the physics baselines: ego frame,
/// at 0 s, -0.5 s and -1.0 s (`None` where not observed).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AgentKinematics {
    /// Box length and width.
    pub size: [f32; 2],
    /// Vehicle, pedestrian or cyclist.
    pub class: Class,
    /// Poses at 0, -0.5 and -1.0 s.
    pub poses: [Option<Pose>; 3],
}

/// One sample.
#[derive(Clone, Debug)]
pub struct Sample {
    /// Scene id.
    pub scene: String,
    /// Present time step in the scene.
    pub present: usize,
    /// The network input.
    pub input: Raster,
    /// Ground-truth earliest occupancy, steps `0 ..= T`, row-major.
    pub eom: Vec<u8>,
    /// Cells covered by unseen vehicles at steps 1..T-1 (0/1), row-major.
    pub unseen: Vec<u8>,
    /// Seen agents (at least one drawn frame in the region), for the baselines.
    pub agents: Vec<AgentKinematics>,
    /// Agents drawn in the raster.
    pub drawn_agents: usize,
    /// The recorded scene's provenance (`None` when simulated).
    pub origin: Option<crate::data::world::Origin>,
    /// The simulated scene's vehicle arrival rate (`None` when recorded).
    pub vehicle_arrival_rate: Option<f32>,
}

/// World-to-ego transform at the ego's present pose.
#[derive(Clone, Copy, Debug)]
pub struct EgoFrame {
    origin: State,
    cos: f32,
    sin: f32,
}

impl EgoFrame {
    /// The frame of `ego`'s state.
    pub fn new(origin: State) -> Self {
        Self {
            origin,
            cos: origin.heading.cos(),
            sin: origin.heading.sin(),
        }
    }

    /// A world point in the ego frame.
    pub fn point(&self, x: f32, y: f32) -> Point {
        let (dx, dy) = (x - self.origin.x, y - self.origin.y);
        Point::new(dx * self.cos + dy * self.sin, -dx * self.sin + dy * self.cos)
    }

    /// A world state in the ego frame, heading wrapped to [-π, π].
    pub fn pose(&self, s: State) -> Pose {
        let p = self.point(s.x, s.y);
        Pose::new(p.x, p.y, wrap_angle(s.heading - self.origin.heading))
    }
}

/// Metres beyond the region within which map pieces are kept.
const MAP_MARGIN_M: f32 = 4.0;

fn near_region(lo: Point, hi: Point, margin: f32) -> bool {
    hi.x >= -BEHIND_M - margin && lo.x <= AHEAD_M + margin && hi.y >= -SIDE_M - margin && lo.y <= SIDE_M + margin
}

fn bbox(points: &[Point]) -> (Point, Point) {
    let mut lo = Point::new(f32::INFINITY, f32::INFINITY);
    let mut hi = Point::new(f32::NEG_INFINITY, f32::NEG_INFINITY);
    for p in points {
        lo = Point::new(lo.x.min(p.x), lo.y.min(p.y));
        hi = Point::new(hi.x.max(p.x), hi.y.max(p.y));
    }
    (lo, hi)
}

fn distance_to_ego(points: &[Point]) -> f32 {
    points.iter().map(|p| p.x.hypot(p.y)).fold(f32::INFINITY, f32::min)
}

/// Douglas-Peucker simplification with `tolerance` metres.
pub fn simplify(points: &[Point], tolerance: f32) -> Vec<Point> {
    fn rec(points: &[Point], tol: f32, keep: &mut [bool], lo: usize, hi: usize) {
        if hi <= lo + 1 {
            return;
        }
        let (a, b) = (points[lo], points[hi]);
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        let len = dx.hypot(dy);
        let mut worst = (0.0f32, lo);
        for (i, p) in points.iter().enumerate().take(hi).skip(lo + 1) {
            let d = if len < 1e-6 {
                (p.x - a.x).hypot(p.y - a.y)
            } else {
                ((p.x - a.x) * dy - (p.y - a.y) * dx).abs() / len
            };
            if d > worst.0 {
                worst = (d, i);
            }
        }
        if worst.0 > tol {
            keep[worst.1] = true;
            rec(points, tol, keep, lo, worst.1);
            rec(points, tol, keep, worst.1, hi);
        }
    }
    if points.len() <= 2 {
        return points.to_vec();
    }
    let mut keep = vec![false; points.len()];
    keep[0] = true;
    keep[points.len() - 1] = true;
    rec(points, tolerance, &mut keep, 0, points.len() - 1);
    points.iter().zip(&keep).filter(|(_, &k)| k).map(|(p, _)| *p).collect()
}

/// The pieces of an ego-frame polyline near the region, each at most
/// `MAX_LANE_POINTS` points (consecutive pieces share a point).
fn clip_polyline(points: &[Point], margin: f32) -> Vec<Vec<Point>> {
    let mut pieces = Vec::new();
    let mut current: Vec<Point> = Vec::new();
    for pair in points.windows(2) {
        let (lo, hi) = bbox(pair);
        if near_region(lo, hi, margin) {
            if current.is_empty() {
                current.push(pair[0]);
            }
            current.push(pair[1]);
            if current.len() == MAX_LANE_POINTS {
                let last = pair[1];
                pieces.push(std::mem::take(&mut current));
                current.push(last);
            }
        } else if current.len() >= 2 {
            pieces.push(std::mem::take(&mut current));
        } else {
            current.clear();
        }
    }
    if current.len() >= 2 {
        pieces.push(current);
    }
    pieces
}

fn to_points(frame: &EgoFrame, pts: &[[f32; 2]]) -> Vec<Point> {
    pts.iter().map(|p| frame.point(p[0], p[1])).collect()
}

/// `points` simplified with a tolerance doubled from 5 cm until it has at
/// most the kernel's vertex limit.
fn simplify_to_fit(points: &[Point]) -> Vec<Point> {
    let mut tol = 0.05;
    let mut s = simplify(points, tol);
    while s.len() > MAX_POLYGON_POINTS {
        tol *= 2.0;
        s = simplify(points, tol);
    }
    s
}

/// An axis-aligned box of the ego frame: `lo` and `hi` corners.
type Rect = (Point, Point);

/// One pass of the clipper: which side of an edge is in, where a segment
/// crosses the edge, and the edge's coordinate.
type ClipPass = (fn(Point, f32) -> bool, fn(Point, Point, f32) -> Point, f32);

/// The part of a polygon inside `rect` (Sutherland-Hodgman): exact for the
/// cell centres inside the box, whatever the polygon's shape (even-odd fill).
pub fn clip_polygon(points: &[Point], rect: Rect) -> Vec<Point> {
    let (lo, hi) = rect;
    let mut out = points.to_vec();
    // Each pass keeps the side of one box edge where `inside` holds.
    let passes: [ClipPass; 4] = [
        (|p, v| p.x >= v, |a, b, v| lerp_at(a, b, (v - a.x) / (b.x - a.x)), lo.x),
        (|p, v| p.x <= v, |a, b, v| lerp_at(a, b, (v - a.x) / (b.x - a.x)), hi.x),
        (|p, v| p.y >= v, |a, b, v| lerp_at(a, b, (v - a.y) / (b.y - a.y)), lo.y),
        (|p, v| p.y <= v, |a, b, v| lerp_at(a, b, (v - a.y) / (b.y - a.y)), hi.y),
    ];
    for (inside, cross, v) in passes {
        let input = std::mem::take(&mut out);
        let Some(&last) = input.last() else { break };
        let mut prev = last;
        for &cur in &input {
            match (inside(prev, v), inside(cur, v)) {
                (true, true) => out.push(cur),
                (true, false) => out.push(cross(prev, cur, v)),
                (false, true) => {
                    out.push(cross(prev, cur, v));
                    out.push(cur);
                }
                (false, false) => {}
            }
            prev = cur;
        }
    }
    out
}

fn lerp_at(a: Point, b: Point, w: f32) -> Point {
    Point::new(a.x + w * (b.x - a.x), a.y + w * (b.y - a.y))
}

/// Deepest split of a large polygon into tiles of the region (4 × 4 tiles).
const MAX_TILE_DEPTH: u32 = 2;
/// Coarsest simplification a tile may take before it is split further, metres.
const TILE_TOLERANCE_M: f32 = 0.25;

/// A polygon too detailed for the kernel's vertex limit, as pieces: the
/// part inside `rect`, split into quarters (at cell edges, so every cell
/// centre falls in one piece) until each piece fits at [`TILE_TOLERANCE_M`].
fn pieces(points: &[Point], rect: Rect, depth: u32, max_depth: u32, out: &mut Vec<Vec<Point>>) {
    let piece = clip_polygon(points, rect);
    if piece.len() < 3 {
        return;
    }
    if simplify(&piece, TILE_TOLERANCE_M).len() <= MAX_POLYGON_POINTS || depth >= max_depth {
        out.push(simplify_to_fit(&piece));
        return;
    }
    let (lo, hi) = rect;
    let cell = eomap::geometry::CELL_M;
    // Middles rounded to a cell edge of the grid (whose edges lie at 40 - k · cell).
    let snap = |v: f32, edge: f32| edge - ((edge - v) / cell).round() * cell;
    let mx = snap((lo.x + hi.x) / 2.0, AHEAD_M);
    let my = snap((lo.y + hi.y) / 2.0, SIDE_M);
    for (a, b) in [
        (lo, Point::new(mx, my)),
        (Point::new(mx, lo.y), Point::new(hi.x, my)),
        (Point::new(lo.x, my), Point::new(mx, hi.y)),
        (Point::new(mx, my), hi),
    ] {
        pieces(points, (a, b), depth + 1, max_depth, out);
    }
}

/// Polygons near the region, nearest first, within the kernel's vertex
/// limit. A polygon that fits it at 5 cm is kept whole; a larger one (a
/// city's drivable area of a hundred vertices) is clipped to the region and,
/// where still too detailed, split into tiles ([`pieces`]), so that its
/// shape inside the region survives. The tiles are as fine as the `cap`
/// allows for all polygons together: pieces past the cap would be dropped
/// farthest first, and the far edge of the region is where unseen vehicles
/// come in, so a coarser whole beats a finer part.
fn polygons(frame: &EgoFrame, polys: &[Vec<[f32; 2]>], cap: usize) -> Vec<Polygon> {
    let cell = eomap::geometry::CELL_M;
    let region: Rect = (
        Point::new(-BEHIND_M - cell, -SIDE_M - cell),
        Point::new(AHEAD_M + cell, SIDE_M + cell),
    );
    let mut kept: Vec<(f32, Vec<Point>)> = Vec::new();
    let mut large: Vec<Vec<Point>> = Vec::new();
    for p in polys.iter().map(|p| to_points(frame, p)) {
        let (lo, hi) = bbox(&p);
        if !near_region(lo, hi, 0.0) {
            continue;
        }
        let whole = simplify(&p, 0.05);
        if whole.len() <= MAX_POLYGON_POINTS {
            kept.push((distance_to_ego(&whole), whole));
        } else {
            large.push(p);
        }
    }
    let mut split = Vec::new();
    for max_depth in (0..=MAX_TILE_DEPTH).rev() {
        split.clear();
        for p in &large {
            pieces(p, region, 0, max_depth, &mut split);
        }
        if kept.len() + split.len() <= cap {
            break;
        }
    }
    kept.extend(split.into_iter().map(|s| (distance_to_ego(&s), s)));
    kept.sort_by(|a, b| a.0.total_cmp(&b.0));
    kept.into_iter()
        .filter_map(|(_, p)| Polygon::new(&p).ok())
        .filter(|p| p.doubled_area().abs() >= 1e-3)
        .take(cap)
        .collect()
}

/// The kernel's track of `track` over the history up to `present`, in the ego
/// frame, as the car observed it (hidden steps are gaps).
fn history_track(frame: &EgoFrame, track: &WorldTrack, present: usize) -> Track {
    let mut t = Track::new(track.class.into(), track.length, track.width);
    for step in present.saturating_sub(HISTORY_STEPS)..=present {
        t.push(track.observed(step).map(|s| frame.pose(s)));
    }
    t
}

/// The ego-frame scene the car knows at `present` (map and tracks up to now).
///
/// Map pieces near the region are kept nearest first up to the kernel's
/// capacities (long or dense polylines are simplified to 5 cm and split);
/// agents observed in the region at any history step are kept, nearest first.
pub fn ego_scene(world: &WorldScene, present: usize) -> Option<(Scene, EgoFrame)> {
    let ego_track = world.tracks.get(world.ego)?;
    let origin = ego_track.at(present)?;
    if present < HISTORY_STEPS {
        return None;
    }
    let frame = EgoFrame::new(origin);
    let mut scene = Scene::new(ego_track.length, ego_track.width);
    for t in present - HISTORY_STEPS..=present {
        scene.ego.push(Some(frame.pose(ego_track.at(t)?)));
    }

    let mut lanes: Vec<(f32, Lane)> = Vec::new();
    for lane in &world.lanes {
        let pts = simplify(&to_points(&frame, &lane.centre), 0.05);
        for piece in clip_polyline(&pts, MAP_MARGIN_M + lane.width) {
            if let Ok(l) = Lane::new(&piece, lane.width) {
                if piece.windows(2).any(|w| w[0] != w[1]) {
                    lanes.push((distance_to_ego(&piece), l));
                }
            }
        }
    }
    lanes.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (_, lane) in lanes.into_iter().take(MAX_LANES) {
        scene.push_lane(lane).ok()?;
    }
    for p in polygons(&frame, &world.crosswalks, MAX_CROSSWALKS) {
        scene.push_crosswalk(p).ok()?;
    }
    for p in polygons(&frame, &world.drivable, MAX_DRIVABLE) {
        scene.push_drivable(p).ok()?;
    }

    let mut agents: Vec<(f32, Track)> = Vec::new();
    for (i, track) in world.tracks.iter().enumerate() {
        if i == world.ego {
            continue;
        }
        let t = history_track(&frame, track, present);
        let nearest = (0..HISTORY_LEN)
            .filter_map(|ago| t.pose_ago(ago))
            .filter(|p| in_region(p.centre()))
            .map(|p| p.x.hypot(p.y))
            .fold(f32::INFINITY, f32::min);
        if !nearest.is_finite() {
            continue;
        }
        agents.push((nearest, t));
    }
    agents.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (_, t) in agents.into_iter().take(MAX_AGENTS) {
        scene.push_agent(t).ok()?;
    }
    debug_assert_eq!(scene.ego.len(), HISTORY_LEN);
    Some((scene, frame))
}

/// The sample at `present`, or `None` when the ego lacks 2 s of history or 3 s of future.
pub fn make_sample(world: &WorldScene, present: usize) -> Option<Sample> {
    let ego_track = world.tracks.get(world.ego)?;
    (present..present + T)
        .all(|t| ego_track.at(t).is_some())
        .then_some(())?;
    let (scene, frame) = ego_scene(world, present)?;
    let mut input = Raster::new();
    input.draw(&scene).ok()?;

    // Ground truth: non-drivable cells are 0; then each other agent's footprint at each step.
    let drivable = input.plane(channel::DRIVABLE);
    let mut eom: Vec<u8> = drivable.iter().map(|&d| if d > 0 { T as u8 } else { 0 }).collect();
    let mut unseen = vec![0u8; CELLS];
    let mut agents = Vec::new();
    for (i, track) in world.tracks.iter().enumerate() {
        if i == world.ego {
            continue;
        }
        // The kernel's rule, so the unseen mask and the prior channel agree on "seen".
        let is_seen = history_track(&frame, track, present).is_seen();
        let is_unseen_vehicle = track.class == Class::Vehicle && !is_seen;
        for k in 0..T {
            let Some(state) = track.at(present + k) else { continue };
            let pose = frame.pose(state);
            box_cells(pose, track.length, track.width, |cell| {
                if let Some(e) = eom.get_mut(cell) {
                    *e = (*e).min(k as u8);
                }
                if is_unseen_vehicle && k >= 1 {
                    unseen[cell] = 1;
                }
            });
        }
        if is_seen {
            let pose_ago = |ago: usize| {
                present
                    .checked_sub(ago)
                    .and_then(|t| track.observed(t))
                    .map(|s| frame.pose(s))
            };
            agents.push(AgentKinematics {
                size: [track.length, track.width],
                class: track.class,
                poses: [pose_ago(0), pose_ago(5), pose_ago(10)],
            });
        }
    }
    Some(Sample {
        scene: world.id.clone(),
        present,
        input,
        eom,
        unseen,
        drawn_agents: scene.agents.len(),
        agents,
        origin: world.origin.clone(),
        vehicle_arrival_rate: world.vehicle_arrival_rate,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::world::{WorldLane, WorldTrack};

    fn straight_scene() -> WorldScene {
        let steps = 60;
        let track = |id, x0: f32, v: f32, y: f32, h: f32| WorldTrack {
            id,
            class: Class::Vehicle,
            length: 4.0,
            width: 2.0,
            states: (0..steps)
                .map(|t| {
                    Some(State {
                        x: x0 + v * t as f32 * 0.1,
                        y,
                        heading: h,
                    })
                })
                .collect(),
            hidden: Vec::new(),
        };
        WorldScene {
            vehicle_arrival_rate: None,
            origin: None,
            id: "t".into(),
            source: "test".into(),
            lanes: vec![
                WorldLane {
                    centre: vec![[-100.0, -1.75], [200.0, -1.75]],
                    width: 3.5,
                    successors: vec![],
                },
                WorldLane {
                    centre: vec![[200.0, 1.75], [-100.0, 1.75]],
                    width: 3.5,
                    successors: vec![],
                },
            ],
            crosswalks: vec![],
            drivable: vec![],
            // Ego at 10 m/s; a car ahead in the same lane; an oncoming car 60 m ahead at present, at 15 m/s (unseen, enters).
            tracks: vec![
                track(0, 0.0, 10.0, -1.75, 0.0),
                track(1, 20.0, 10.0, -1.75, 0.0),
                track(2, 110.0, -15.0, 1.75, std::f32::consts::PI),
            ],
            ego: 0,
        }
    }

    #[test]
    fn ground_truth_follows_the_contract() {
        let world = straight_scene();
        let s = make_sample(&world, 20).unwrap();
        // Ego frame: the ego lane is y = 0, the oncoming lane y = 3.5.
        // Off-road cells are 0, the car ahead is at 0 where it is now, free road is T.
        let row_of = |x: f32, y: f32| eomap::geometry::cell_of(Point::new(x, y)).unwrap().index();
        assert_eq!(s.eom[row_of(10.0, 20.0)], 0, "off-road");
        assert_eq!(s.eom[row_of(20.0, 0.0)], 0, "the car ahead is 20 m ahead now");
        assert_eq!(s.eom[row_of(0.0, 0.0)], T as u8, "the ego is never its own obstacle");
        assert_eq!(
            s.eom[row_of(10.0, 3.5)],
            T as u8,
            "the oncoming car passes 10 m after 3 s"
        );
        // The oncoming car is 60 m ahead at present; in the frame of now it reaches the front edge
        // (its front at 40 m) after 18 m, at step 12.
        assert!(s.unseen.contains(&1), "oncoming car is unseen and enters");
        let cell = row_of(39.0, 3.5);
        assert!(s.eom[cell] > 0 && s.eom[cell] < T as u8, "{}", s.eom[cell]);
        assert_eq!(s.unseen[cell], 1);
        // Seen: the car ahead only.
        assert_eq!(s.agents.len(), 1);
        assert_eq!(s.drawn_agents, 1);
        // The car ahead is drawn in the vehicle channel at full intensity.
        assert_eq!(s.input.plane(channel::VEHICLES)[row_of(20.0, 0.0)], 127);
    }

    #[test]
    fn no_sample_without_history_or_future() {
        let world = straight_scene();
        assert!(make_sample(&world, 19).is_none());
        assert!(make_sample(&world, 31).is_none());
        assert!(make_sample(&world, 30).is_some());
    }

    #[test]
    fn simplify_keeps_corners() {
        let pts: Vec<Point> = (0..=20)
            .map(|i| Point::new(i as f32, 0.0))
            .chain((1..=20).map(|i| Point::new(20.0, i as f32)))
            .collect();
        let s = simplify(&pts, 0.05);
        assert_eq!(
            s,
            vec![Point::new(0.0, 0.0), Point::new(20.0, 0.0), Point::new(20.0, 20.0)]
        );
    }
}
