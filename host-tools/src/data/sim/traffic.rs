//! Agents moving over a layout: IDM car following, junction rules,
//! pedestrians and cyclists; the result is a [`WorldScene`].

use super::layout::{random_layout, transform, Control, Layout, Turn, V2};
use crate::data::world::{Class, State, WorldLane, WorldScene, WorldTrack};
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const DT: f32 = 0.1;
/// Seconds of traffic before the ego appears.
const WARM_UP_S: f32 = 25.0;
/// Longest drive of the ego.
const EGO_DRIVE_S: f32 = 30.0;

/// A path: the concatenated centre lines of a route.
#[derive(Clone, Debug)]
struct Path {
    points: Vec<V2>,
    /// Cumulative arc length at each point.
    s: Vec<f32>,
    /// Route lanes and the arc length at which each starts.
    lanes: Vec<(usize, f32)>,
}

impl Path {
    fn new(layout: &Layout, route: &[usize]) -> Self {
        let mut points: Vec<V2> = Vec::new();
        let mut lanes = Vec::new();
        let mut s = Vec::new();
        for &l in route {
            let pts = &layout.lanes[l].points;
            let start = if points.is_empty() { 0 } else { 1 };
            lanes.push((l, s.last().copied().unwrap_or(0.0)));
            for &p in &pts[start.min(pts.len())..] {
                let len = points.last().map_or(0.0, |q: &V2| (p[0] - q[0]).hypot(p[1] - q[1]));
                s.push(s.last().copied().unwrap_or(0.0) + len);
                points.push(p);
            }
        }
        Self { points, s, lanes }
    }

    fn length(&self) -> f32 {
        self.s.last().copied().unwrap_or(0.0)
    }

    /// Position and heading at arc length `at` (clamped).
    fn at(&self, at: f32) -> (V2, f32) {
        let i = match self.s.binary_search_by(|v| v.total_cmp(&at)) {
            Ok(i) => i.min(self.points.len().saturating_sub(2)),
            Err(i) => i.saturating_sub(1).min(self.points.len().saturating_sub(2)),
        };
        let (a, b) = (self.points[i], self.points[i + 1]);
        let seg = (self.s[i + 1] - self.s[i]).max(1e-6);
        let t = ((at - self.s[i]) / seg).clamp(0.0, 1.0);
        (
            [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t],
            (b[1] - a[1]).atan2(b[0] - a[0]),
        )
    }

    /// The route lane at arc length `at`, and where that lane starts and ends on the path.
    fn lane_at(&self, at: f32) -> (usize, usize, f32, f32) {
        let k = self.lanes.iter().rposition(|&(_, s0)| s0 <= at).unwrap_or(0);
        let end = self.lanes.get(k + 1).map_or(self.length(), |&(_, s)| s);
        (k, self.lanes[k].0, self.lanes[k].1, end)
    }
}

#[derive(Clone, Debug)]
struct Driver {
    desired_speed: f32,
    max_accel: f32,
    comfortable_decel: f32,
    headway_s: f32,
    min_gap: f32,
}

#[derive(Clone, Debug)]
enum Motion {
    /// Follows a path with IDM.
    Drive {
        path: Path,
        s: f32,
        v: f32,
        driver: Driver,
        stopped_s: f32,
        cleared_stop: usize,
    },
    /// Walks a straight line.
    Walk { from: V2, to: V2, t: f32, speed: f32 },
    /// Stands still.
    Parked,
}

#[derive(Clone, Debug)]
struct Agent {
    track: usize,
    class: Class,
    length: f32,
    width: f32,
    pose: (V2, f32),
    motion: Motion,
    alive: bool,
}

/// Vehicle body sizes (length, width ranges) and mix.
fn vehicle_size(rng: &mut impl Rng) -> (f32, f32) {
    match rng.random_range(0..100) {
        0..=69 => (rng.random_range(4.1..4.9), rng.random_range(1.7..1.9)),
        70..=84 => (rng.random_range(5.0..5.6), rng.random_range(1.9..2.1)),
        85..=94 => (rng.random_range(7.0..10.0), rng.random_range(2.3..2.55)),
        _ => (rng.random_range(11.0..12.5), rng.random_range(2.45..2.55)),
    }
}

fn random_route(layout: &Layout, rng: &mut impl Rng, start: usize) -> Vec<usize> {
    let mut route = vec![start];
    while let Some(&last) = route.last() {
        let next = &layout.lanes[last].successors;
        if next.is_empty() || route.len() > 12 {
            break;
        }
        route.push(next[rng.random_range(0..next.len())]);
    }
    route
}

struct World {
    layout: Layout,
    agents: Vec<Agent>,
    tracks: Vec<WorldTrack>,
    step: usize,
}

impl World {
    fn signal_green(&self, junction: usize, phase: u8) -> (bool, f32) {
        let j = &self.layout.junctions[junction];
        let cycle = 2.0 * (j.green_s + 3.0);
        let t = (self.step as f32 * DT) % cycle;
        let start = phase as f32 * (j.green_s + 3.0);
        let into = t - start;
        let green = (0.0..j.green_s).contains(&into);
        (green, j.green_s - into)
    }

    /// Gap to the nearest road user ahead on `path` from `s`, and its speed.
    fn leader(&self, me: usize, path: &Path, s: f32, v: f32) -> Option<(f32, f32)> {
        let a = &self.agents[me];
        let look = (v * 4.0 + 15.0).min(70.0);
        let (here, _) = path.at(s);
        let mut best: Option<(f32, f32)> = None;
        for (j, o) in self.agents.iter().enumerate() {
            if j == me || !o.alive {
                continue;
            }
            let p = o.pose.0;
            if (p[0] - here[0]).hypot(p[1] - here[1]) > look + o.length {
                continue;
            }
            let mut d = 1.0;
            while d <= look {
                let (q, h) = path.at(s + d);
                let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
                let lateral = (-dx * h.sin() + dy * h.cos()).abs();
                let along = dx * h.cos() + dy * h.sin();
                if lateral < 0.5 * (a.width + o.width) + 0.2 && along.abs() < 1.5 {
                    let heading_diff = eomap::geometry::wrap_angle(o.pose.1 - h).abs();
                    // Same-direction road users and pedestrians block; crossing
                    // vehicles are left to the junction rules.
                    let blocks =
                        o.class == Class::Pedestrian || heading_diff < 1.0 || matches!(o.motion, Motion::Parked);
                    if blocks {
                        let gap = (d + along - 0.5 * (a.length + o.length)).max(0.1);
                        let speed = match &o.motion {
                            Motion::Drive { v, .. } => *v * heading_diff.cos().max(0.0),
                            _ => 0.0,
                        };
                        if best.is_none_or(|(g, _)| gap < g) {
                            best = Some((gap, speed));
                        }
                    }
                    break;
                }
                d += 1.5;
            }
        }
        best
    }

    /// The junction ahead is clear of crossing traffic: nothing inside it that
    /// is not us, and nothing approaching on `watch_arms` within `distance`.
    fn junction_clear(&self, me: usize, junction: usize, watch: &dyn Fn(usize) -> bool, distance: f32) -> bool {
        let j = &self.layout.junctions[junction];
        self.agents.iter().enumerate().all(|(i, o)| {
            if i == me || !o.alive || o.class == Class::Pedestrian || matches!(o.motion, Motion::Parked) {
                return true;
            }
            let p = o.pose.0;
            let r = (p[0] - j.centre[0]).hypot(p[1] - j.centre[1]);
            if r < j.radius {
                return false;
            }
            if let Motion::Drive { path, s, v, .. } = &o.motion {
                let (_, lane, _, _) = path.lane_at(*s);
                if let Some((jj, arm)) = self.layout.lanes[lane].approach {
                    if jj == junction && watch(arm) && r < distance + j.radius && *v > 0.5 {
                        return false;
                    }
                }
            }
            true
        })
    }

    /// Distance to a stop the junction rules demand on the path ahead, if any.
    fn stop_ahead(&self, me: usize, path: &Path, s: f32, v: f32, stopped_s: f32, cleared_stop: usize) -> Option<f32> {
        let (k, lane, _, end) = path.lane_at(s);
        let next = path.lanes.get(k + 1)?.0;
        let dist = end - s;
        if dist > 60.0 {
            return None;
        }
        let l = &self.layout.lanes[next];
        let junction = l.junction?;
        let (_, arm) = self.layout.lanes[lane].approach?;
        let arms = self.layout.junctions[junction].arms.len();
        let opposite =
            |a: usize| arms == 4 && a == (arm + 2) % 4 || arms == 3 && a != arm && (a + arm).is_multiple_of(2);
        let must_stop = match l.control {
            Control::Signal(phase) => {
                let (green, left) = self.signal_green(junction, phase);
                let can_clear = left * v.max(3.0) > dist;
                if !green || (!can_clear && dist > v * v / 6.0 + 2.0) {
                    true
                } else {
                    l.turn == Turn::Left && dist < 8.0 && !self.junction_clear(me, junction, &opposite, 45.0)
                }
            }
            Control::Stop => {
                cleared_stop != next && (stopped_s < 1.0 || !self.junction_clear(me, junction, &|a| a != arm, 40.0))
            }
            Control::None => false,
        };
        must_stop.then_some((dist - 1.0).max(0.0))
    }

    fn step_agents(&mut self) {
        let n = self.agents.len();
        let mut updates: Vec<Option<Motion>> = vec![None; n];
        for (i, update) in updates.iter_mut().enumerate() {
            let a = &self.agents[i];
            if !a.alive {
                continue;
            }
            *update = Some(match &a.motion {
                Motion::Drive {
                    path,
                    s,
                    v,
                    driver,
                    stopped_s,
                    cleared_stop,
                } => {
                    let (s, v) = (*s, *v);
                    let mut gap_speed = self.leader(i, path, s, v);
                    if let Some(stop) = self.stop_ahead(i, path, s, v, *stopped_s, *cleared_stop) {
                        if gap_speed.is_none_or(|(g, _)| stop < g) {
                            gap_speed = Some((stop.max(0.1), 0.0));
                        }
                    }
                    // Intelligent Driver Model.
                    let free = 1.0 - (v / driver.desired_speed).powi(4);
                    let interaction = gap_speed.map_or(0.0, |(gap, lead_v)| {
                        let dv = v - lead_v;
                        let desired = driver.min_gap
                            + (v * driver.headway_s
                                + v * dv / (2.0 * (driver.max_accel * driver.comfortable_decel).sqrt()))
                            .max(0.0);
                        (desired / gap).powi(2)
                    });
                    let accel = (driver.max_accel * (free - interaction)).clamp(-8.0, driver.max_accel);
                    let new_v = (v + accel * DT).max(0.0);
                    let new_s = s + 0.5 * (v + new_v) * DT;
                    let stopped = if new_v < 0.3 { stopped_s + DT } else { 0.0 };
                    // A stop line is cleared once we stood at it and the junction let us go.
                    let (k, _, _, end) = path.lane_at(new_s);
                    let mut cleared = *cleared_stop;
                    if let Some(&(next, _)) = path.lanes.get(k + 1) {
                        let at_stop_line = end - new_s < 3.0 && self.layout.lanes[next].control == Control::Stop;
                        if at_stop_line && self.stop_ahead(i, path, new_s, new_v, stopped, usize::MAX).is_none() {
                            cleared = next;
                        }
                    }
                    Motion::Drive {
                        path: path.clone(),
                        s: new_s,
                        v: new_v,
                        driver: driver.clone(),
                        stopped_s: stopped,
                        cleared_stop: cleared,
                    }
                }
                Motion::Walk { from, to, t, speed } => {
                    let len = (to[0] - from[0]).hypot(to[1] - from[1]).max(0.1);
                    Motion::Walk {
                        from: *from,
                        to: *to,
                        t: t + speed * DT / len,
                        speed: *speed,
                    }
                }
                Motion::Parked => Motion::Parked,
            });
        }
        for (a, u) in self.agents.iter_mut().zip(updates) {
            let Some(m) = u else { continue };
            match &m {
                Motion::Drive { path, s, .. } => {
                    if *s >= path.length() - 0.5 {
                        a.alive = false;
                    } else {
                        a.pose = path.at(*s);
                    }
                }
                Motion::Walk { from, to, t, .. } => {
                    if *t >= 1.0 {
                        a.alive = false;
                    } else {
                        a.pose = (
                            [from[0] + (to[0] - from[0]) * t, from[1] + (to[1] - from[1]) * t],
                            (to[1] - from[1]).atan2(to[0] - from[0]),
                        );
                    }
                }
                Motion::Parked => {}
            }
            a.motion = m;
        }
    }

    fn spawn(&mut self, class: Class, length: f32, width: f32, pose: (V2, f32), motion: Motion) -> usize {
        let track = self.tracks.len();
        self.tracks.push(WorldTrack {
            id: track as i64,
            class,
            length,
            width,
            states: vec![None; self.step],
            hidden: Vec::new(),
        });
        self.agents.push(Agent {
            track,
            class,
            length,
            width,
            pose,
            motion,
            alive: true,
        });
        self.agents.len() - 1
    }

    fn lane_entry_clear(&self, lane: usize) -> bool {
        let p = self.layout.lanes[lane].points[0];
        self.agents
            .iter()
            .filter(|a| a.alive)
            .all(|a| (a.pose.0[0] - p[0]).hypot(a.pose.0[1] - p[1]) > 18.0)
    }

    fn spawn_vehicle(&mut self, rng: &mut impl Rng, lane: usize, class: Class) -> Option<usize> {
        if !self.lane_entry_clear(lane) {
            return None;
        }
        let route = random_route(&self.layout, rng, lane);
        let path = Path::new(&self.layout, &route);
        let (length, width, driver) = if class == Class::Cyclist {
            let d = Driver {
                desired_speed: rng.random_range(3.5..6.5),
                max_accel: 1.0,
                comfortable_decel: 2.0,
                headway_s: 1.0,
                min_gap: 1.5,
            };
            (rng.random_range(1.6..1.9), rng.random_range(0.55..0.7), d)
        } else {
            let (l, w) = vehicle_size(rng);
            let heavy = l > 6.5;
            let d = Driver {
                desired_speed: rng.random_range(8.0..16.5) * if heavy { 0.85 } else { 1.0 },
                max_accel: if heavy {
                    rng.random_range(0.7..1.3)
                } else {
                    rng.random_range(1.2..2.5)
                },
                comfortable_decel: rng.random_range(1.5..3.0),
                headway_s: rng.random_range(1.0..1.8),
                min_gap: rng.random_range(1.5..3.0),
            };
            (l, w, d)
        };
        let v = driver.desired_speed * rng.random_range(0.6..1.0);
        let pose = path.at(0.0);
        let motion = Motion::Drive {
            path,
            s: 0.0,
            v,
            driver,
            stopped_s: 0.0,
            cleared_stop: usize::MAX,
        };
        Some(self.spawn(class, length, width, pose, motion))
    }

    fn record(&mut self) {
        for a in &self.agents {
            let state = a.alive.then_some(State {
                x: a.pose.0[0],
                y: a.pose.0[1],
                heading: a.pose.1,
            });
            self.tracks[a.track].states.push(state);
        }
        self.step += 1;
    }
}

/// Vehicles per entry lane per second, light to dense: the range each
/// scene's [`ArrivalRates::vehicle`] is drawn from.
pub const VEHICLE_RATE: std::ops::Range<f32> = 0.04..0.4;

/// How often road users arrive in a scene, drawn once per scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArrivalRates {
    /// Vehicles per entry lane per second, in [`VEHICLE_RATE`].
    pub vehicle: f32,
    /// Cyclists per outermost entry lane per second.
    pub cyclist: f32,
    /// Pedestrians per crosswalk per second.
    pub pedestrian: f32,
}

/// The first draws of scene `index` of `seed`: its layout, placed, and its
/// rates; the generator is left where the traffic goes on from.
fn scene_setup(seed: u64, index: u64) -> (ChaCha8Rng, Layout, ArrivalRates) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ index);
    let mut layout = random_layout(&mut rng);
    let angle = rng.random_range(0.0..std::f32::consts::TAU);
    let shift = [rng.random_range(-500.0..500.0), rng.random_range(-500.0..500.0)];
    transform(&mut layout, angle, shift);
    let rates = ArrivalRates {
        vehicle: rng.random_range(VEHICLE_RATE),
        cyclist: rng.random_range(0.0..0.03),
        pedestrian: rng.random_range(0.0..0.15),
    };
    (rng, layout, rates)
}

/// The rates scene `index` of `seed` was simulated with, without simulating
/// it: what the seen-future oracle may be told (`eval::oracle`).
pub fn arrival_rates(seed: u64, index: u64) -> ArrivalRates {
    scene_setup(seed, index).2
}

/// A scene's id: `sim-{seed}-{index}-{kind}`; samples add `@{step}`.
fn scene_id(seed: u64, index: u64, kind: impl std::fmt::Display) -> String {
    format!("sim-{seed}-{index}-{kind}")
}

/// The seed and index of a simulated scene from its id or a sample's id
/// (`sim-3-0-cross@242`); `None` for any other source's ids.
pub fn parse_scene_id(id: &str) -> Option<(u64, u64)> {
    let scene = id.split_once('@').map_or(id, |(scene, _)| scene);
    let mut parts = scene.strip_prefix("sim-")?.splitn(3, '-');
    let seed = parts.next()?.parse().ok()?;
    let index = parts.next()?.parse().ok()?;
    parts.next().filter(|kind| !kind.is_empty())?;
    Some((seed, index))
}

/// Simulates one scene; deterministic in `seed` and `index`.
pub fn simulate_scene(seed: u64, index: u64) -> WorldScene {
    let (mut rng, layout, rates) = scene_setup(seed, index);
    let kind = layout.kind;

    let mut has_predecessor = vec![false; layout.lanes.len()];
    for l in &layout.lanes {
        for &s in &l.successors {
            has_predecessor[s] = true;
        }
    }
    let entries: Vec<usize> = (0..layout.lanes.len())
        .filter(|&l| !has_predecessor[l] && layout.lanes[l].junction.is_none())
        .collect();
    let ArrivalRates {
        vehicle: rate,
        cyclist: cyclist_rate,
        pedestrian: pedestrian_rate,
    } = rates;

    let mut world = World {
        layout,
        agents: Vec::new(),
        tracks: Vec::new(),
        step: 0,
    };
    let slots: Vec<(V2, f32)> = world.layout.parking.iter().flat_map(|p| p.slots.clone()).collect();
    for (p, h) in slots {
        let (l, w) = vehicle_size(&mut rng);
        let (l, w) = (l.min(5.6), w.min(2.1));
        world.spawn(Class::Vehicle, l, w, (p, h), Motion::Parked);
    }

    let warm_steps = (WARM_UP_S / DT) as usize;
    let total_steps = warm_steps + (EGO_DRIVE_S / DT) as usize;
    let mut ego = None;
    for step in 0..total_steps {
        for &lane in &entries {
            if rng.random::<f32>() < rate * DT {
                world.spawn_vehicle(&mut rng, lane, Class::Vehicle);
            }
            if world.layout.lanes[lane].outermost && rng.random::<f32>() < cyclist_rate * DT {
                world.spawn_vehicle(&mut rng, lane, Class::Cyclist);
            }
        }
        for c in 0..world.layout.crosswalks.len() {
            if rng.random::<f32>() < pedestrian_rate * DT {
                let cw = &world.layout.crosswalks[c];
                let (from, to) = if rng.random_bool(0.5) {
                    (cw.ends[0], cw.ends[1])
                } else {
                    (cw.ends[1], cw.ends[0])
                };
                let jitter = rng.random_range(-1.2..1.2);
                let along = [to[1] - from[1], from[0] - to[0]];
                let n = along[0].hypot(along[1]).max(1e-6);
                let off = [along[0] / n * jitter, along[1] / n * jitter];
                let (from, to) = ([from[0] + off[0], from[1] + off[1]], [to[0] + off[0], to[1] + off[1]]);
                let speed = rng.random_range(1.0..1.7);
                let size = rng.random_range(0.4..0.7);
                world.spawn(
                    Class::Pedestrian,
                    size,
                    size,
                    (from, 0.0),
                    Motion::Walk {
                        from,
                        to,
                        t: 0.0,
                        speed,
                    },
                );
            }
        }
        if ego.is_none() && step >= warm_steps - 30 {
            // The ego enters like any vehicle, on a random entry lane, as a car.
            let lane = entries[rng.random_range(0..entries.len())];
            if let Some(i) = world.spawn_vehicle(&mut rng, lane, Class::Vehicle) {
                let a = &mut world.agents[i];
                a.length = rng.random_range(4.5..4.9);
                a.width = rng.random_range(1.8..1.95);
                world.tracks[a.track].length = a.length;
                world.tracks[a.track].width = a.width;
                ego = Some(a.track);
            }
        }
        world.step_agents();
        world.record();
    }

    let World { layout, tracks, .. } = world;
    WorldScene {
        origin: None,
        vehicle_arrival_rate: Some(rates.vehicle),
        id: scene_id(seed, index, kind),
        source: format!("eomap simulate --seed {seed}"),
        lanes: layout
            .lanes
            .iter()
            .map(|l| WorldLane {
                centre: l.points.clone(),
                width: l.width,
                successors: l.successors.clone(),
            })
            .collect(),
        crosswalks: layout.crosswalks.iter().map(|c| c.polygon.clone()).collect(),
        drivable: layout
            .drivable
            .iter()
            .cloned()
            .chain(layout.parking.iter().map(|p| p.polygon.clone()))
            .collect(),
        tracks,
        ego: ego.unwrap_or(0),
    }
}

/// Present times to sample a scene at: every 0.5 s of the ego's drive with
/// 2 s of history and 3 s of future.
pub fn sample_times(scene: &WorldScene) -> Vec<usize> {
    let ego = &scene.tracks[scene.ego];
    let valid: Vec<usize> = (0..ego.states.len()).filter(|&t| ego.at(t).is_some()).collect();
    let (Some(&first), Some(&last)) = (valid.first(), valid.last()) else {
        return vec![];
    };
    let history = eomap::geometry::HISTORY_STEPS;
    let future = eomap::geometry::T;
    (first + history..last.saturating_sub(future - 1))
        .step_by(5)
        .filter(|&t| (t - history..t + future).all(|k| ego.at(k).is_some()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scene_id_and_its_samples_ids_give_back_seed_and_index() {
        let scene = simulate_scene(3, 4);
        assert_eq!(parse_scene_id(&scene.id), Some((3, 4)));
        assert_eq!(parse_scene_id(&format!("{}@242", scene.id)), Some((3, 4)));
        assert_eq!(
            parse_scene_id(&scene_id(u64::MAX, 0, "t-junction")),
            Some((u64::MAX, 0))
        );
    }

    #[test]
    fn ids_of_other_sources_have_no_scene() {
        for id in [
            "womd-0@10",
            "sim-3-0",
            "sim-3-0-",
            "sim-x-0-cross@1",
            "sim--0-cross",
            "",
            "@",
        ] {
            assert_eq!(parse_scene_id(id), None, "{id}");
        }
    }

    #[test]
    fn the_rates_are_drawn_per_scene_within_their_ranges() {
        let rates: Vec<ArrivalRates> = (0..20).map(|i| arrival_rates(5, i)).collect();
        assert!(rates.iter().all(|r| VEHICLE_RATE.contains(&r.vehicle)));
        assert!(rates
            .iter()
            .all(|r| (0.0..0.03).contains(&r.cyclist) && (0.0..0.15).contains(&r.pedestrian)));
        assert!(rates.windows(2).any(|w| w[0] != w[1]), "scenes draw their own rates");
        assert_eq!(arrival_rates(5, 7), rates[7], "deterministic in seed and index");
        // The scene carries its own rate into its samples' metadata.
        assert_eq!(simulate_scene(5, 7).vehicle_arrival_rate, Some(rates[7].vehicle));
    }
}
