//! Road layouts: a lane graph with junction control, crosswalks and parking
//! strips, built in a local frame and then rotated and shifted at random.

use rand::Rng;
use std::f32::consts::{FRAC_PI_2, PI, TAU};

/// A 2-D point or vector.
pub type V2 = [f32; 2];

/// How vehicles enter a lane from the one before.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Control {
    /// Free flow.
    None,
    /// A signal; green in this phase (0 or 1).
    Signal(u8),
    /// Stop, then go when the junction is clear.
    Stop,
}

/// The manoeuvre a junction connector makes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Turn {
    /// Not a connector, or straight across.
    Straight,
    /// Across oncoming traffic: yield to it.
    Left,
    /// To the near side.
    Right,
}

/// A lane of the graph.
#[derive(Clone, Debug)]
pub struct SimLane {
    /// Centre line, direction of travel.
    pub points: Vec<V2>,
    /// Full width.
    pub width: f32,
    /// Lanes to continue into.
    pub successors: Vec<usize>,
    /// Control at the entry of this lane (for connectors).
    pub control: Control,
    /// Manoeuvre (for connectors).
    pub turn: Turn,
    /// Junction this lane is inside, if a connector.
    pub junction: Option<usize>,
    /// Cyclists may ride it (outermost lanes).
    pub outermost: bool,
    /// An arm's incoming lane leads into junction `j` from arm `arm`.
    pub approach: Option<(usize, usize)>,
}

/// A junction: its centre and radius, its signal cycle.
#[derive(Clone, Debug)]
pub struct Junction {
    /// Centre.
    pub centre: V2,
    /// Radius of the junction box.
    pub radius: f32,
    /// Seconds of green per phase.
    pub green_s: f32,
    /// Whether it is signalised (else stop/priority).
    pub signalised: bool,
    /// Unit directions of its arms (outwards).
    pub arms: Vec<V2>,
}

/// A crosswalk: polygon, and the two ends pedestrians walk between.
#[derive(Clone, Debug)]
pub struct Crosswalk {
    /// Corners.
    pub polygon: Vec<V2>,
    /// Walking line endpoints.
    pub ends: [V2; 2],
}

/// A parking strip: polygon and the slots along it.
#[derive(Clone, Debug)]
pub struct ParkingStrip {
    /// Corners.
    pub polygon: Vec<V2>,
    /// Slot centres with heading.
    pub slots: Vec<(V2, f32)>,
}

/// A whole layout.
#[derive(Clone, Debug, Default)]
pub struct Layout {
    /// What kind of layout, for ids.
    pub kind: &'static str,
    /// The lane graph.
    pub lanes: Vec<SimLane>,
    /// Junctions.
    pub junctions: Vec<Junction>,
    /// Crosswalks.
    pub crosswalks: Vec<Crosswalk>,
    /// Parking strips.
    pub parking: Vec<ParkingStrip>,
    /// Drivable polygons (junction boxes).
    pub drivable: Vec<Vec<V2>>,
}

fn add(a: V2, b: V2) -> V2 {
    [a[0] + b[0], a[1] + b[1]]
}
fn scale(a: V2, s: f32) -> V2 {
    [a[0] * s, a[1] * s]
}
fn left_of(d: V2) -> V2 {
    [-d[1], d[0]]
}
fn unit(angle: f32) -> V2 {
    [angle.cos(), angle.sin()]
}

/// Offsets a polyline sideways (positive = left).
fn offset(points: &[V2], by: f32) -> Vec<V2> {
    (0..points.len())
        .map(|i| {
            let a = points[i.saturating_sub(1)];
            let b = points[(i + 1).min(points.len() - 1)];
            let d = [b[0] - a[0], b[1] - a[1]];
            let len = d[0].hypot(d[1]).max(1e-6);
            add(points[i], scale(left_of([d[0] / len, d[1] / len]), by))
        })
        .collect()
}

fn cubic(p0: V2, d0: V2, p1: V2, d1: V2, n: usize) -> Vec<V2> {
    let dist = (p1[0] - p0[0]).hypot(p1[1] - p0[1]);
    let c0 = add(p0, scale(d0, dist * 0.4));
    let c1 = add(p1, scale(d1, -dist * 0.4));
    (0..=n)
        .map(|i| {
            let t = i as f32 / n as f32;
            let u = 1.0 - t;
            let w = [u * u * u, 3.0 * u * u * t, 3.0 * u * t * t, t * t * t];
            [
                w[0] * p0[0] + w[1] * c0[0] + w[2] * c1[0] + w[3] * p1[0],
                w[0] * p0[1] + w[1] * c0[1] + w[2] * c1[1] + w[3] * p1[1],
            ]
        })
        .collect()
}

fn lane(points: Vec<V2>, width: f32) -> SimLane {
    SimLane {
        points,
        width,
        successors: vec![],
        control: Control::None,
        turn: Turn::Straight,
        junction: None,
        outermost: false,
        approach: None,
    }
}

fn rect(centre: V2, along: V2, half_len: f32, half_wid: f32) -> Vec<V2> {
    let side = left_of(along);
    [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        .iter()
        .map(|&(a, b)| add(centre, add(scale(along, a * half_len), scale(side, b * half_wid))))
        .collect()
}

/// Road parameters drawn once per layout.
struct Road {
    width: f32,
    lanes_fwd: usize,
    lanes_bwd: usize,
}

impl Road {
    fn half_width(&self) -> f32 {
        self.width * self.lanes_fwd.max(self.lanes_bwd) as f32
    }
}

/// Adds the lanes of a two-way road along `reference` (forward lanes on its
/// right). Returns (forward lane ids, backward lane ids), innermost first.
fn add_road(layout: &mut Layout, reference: &[V2], road: &Road) -> (Vec<usize>, Vec<usize>) {
    let mut fwd = Vec::new();
    let mut bwd = Vec::new();
    for i in 0..road.lanes_fwd {
        let mut l = lane(offset(reference, -(i as f32 + 0.5) * road.width), road.width);
        l.outermost = i + 1 == road.lanes_fwd;
        fwd.push(layout.lanes.len());
        layout.lanes.push(l);
    }
    for i in 0..road.lanes_bwd {
        let mut pts = offset(reference, (i as f32 + 0.5) * road.width);
        pts.reverse();
        let mut l = lane(pts, road.width);
        l.outermost = i + 1 == road.lanes_bwd;
        bwd.push(layout.lanes.len());
        layout.lanes.push(l);
    }
    (fwd, bwd)
}

fn add_parking(layout: &mut Layout, rng: &mut impl Rng, start: V2, dir: V2, length: f32, edge: f32) {
    let side = left_of(dir);
    let centre_line = add(start, scale(side, -(edge + 1.3)));
    let centre = add(centre_line, scale(dir, length / 2.0));
    let polygon = rect(centre, dir, length / 2.0, 1.3);
    let mut slots = Vec::new();
    let mut s = 3.0;
    while s < length - 3.0 {
        if rng.random_bool(0.45) {
            slots.push((add(centre_line, scale(dir, s)), dir[1].atan2(dir[0])));
        }
        s += 6.5;
    }
    layout.parking.push(ParkingStrip { polygon, slots });
}

fn add_crosswalk(layout: &mut Layout, at: V2, along_road: V2, half_road: f32) {
    let polygon = rect(at, along_road, 2.0, half_road + 0.5);
    let side = left_of(along_road);
    let ends = [
        add(at, scale(side, -(half_road + 1.5))),
        add(at, scale(side, half_road + 1.5)),
    ];
    layout.crosswalks.push(Crosswalk { polygon, ends });
}

/// A junction with arms in the given directions; `priority_arms` (for
/// unsignalised junctions) are the main road.
fn junction(
    layout: &mut Layout,
    rng: &mut impl Rng,
    arm_angles: &[f32],
    road: &Road,
    signalised: bool,
    priority_arms: &[usize],
    arm_length: f32,
) {
    let j = layout.junctions.len();
    let radius = road.half_width() + 4.0;
    let arms: Vec<V2> = arm_angles.iter().map(|&a| unit(a)).collect();
    // For each arm: incoming lanes (towards the centre), outgoing lanes (away).
    let mut incoming: Vec<Vec<usize>> = Vec::new();
    let mut outgoing: Vec<Vec<usize>> = Vec::new();
    for (a, &dir) in arms.iter().enumerate() {
        // Reference line from the far end to the junction edge: forward lanes run inwards.
        let far = scale(dir, arm_length);
        let near = scale(dir, radius);
        let n = (arm_length / 20.0) as usize;
        let reference: Vec<V2> = (0..=n)
            .map(|i| {
                let t = i as f32 / n as f32;
                [far[0] + (near[0] - far[0]) * t, far[1] + (near[1] - far[1]) * t]
            })
            .collect();
        let (fwd, bwd) = add_road(layout, &reference, road);
        for &l in &fwd {
            layout.lanes[l].approach = Some((j, a));
        }
        incoming.push(fwd);
        outgoing.push(bwd);
        let inward = scale(dir, -1.0);
        add_crosswalk(layout, scale(dir, radius + 2.5), inward, road.half_width());
        if rng.random_bool(0.5) {
            add_parking(
                layout,
                rng,
                add(scale(dir, radius + 8.0), [0.0, 0.0]),
                dir,
                arm_length - radius - 20.0,
                road.width * road.lanes_bwd as f32,
            );
        }
    }
    // Connectors.
    let phase_of = |a: usize| (a % 2) as u8;
    for a in 0..arms.len() {
        for b in 0..arms.len() {
            if a == b {
                continue;
            }
            // Angle from the inbound direction (towards centre) to the outbound direction.
            let inbound = scale(arms[a], -1.0);
            let outbound = arms[b];
            let cross = inbound[0] * outbound[1] - inbound[1] * outbound[0];
            let dot = inbound[0] * outbound[0] + inbound[1] * outbound[1];
            let turn = if dot > 0.7 {
                Turn::Straight
            } else if cross > 0.0 {
                Turn::Left
            } else {
                Turn::Right
            };
            let (ins, outs) = (&incoming[a], &outgoing[b]);
            let pairs: Vec<(usize, usize)> = match turn {
                Turn::Straight => ins.iter().zip(outs.iter()).map(|(&i, &o)| (i, o)).collect(),
                Turn::Left => vec![(ins[0], outs[0])],
                Turn::Right => vec![(*ins.last().unwrap(), *outs.last().unwrap())],
            };
            for (i, o) in pairs {
                let p0 = *layout.lanes[i].points.last().unwrap();
                let p1 = layout.lanes[o].points[0];
                let pts = cubic(p0, inbound, p1, outbound, 12);
                let mut c = lane(pts, road.width);
                c.junction = Some(j);
                c.turn = turn;
                c.outermost = turn == Turn::Right || (turn == Turn::Straight && layout.lanes[o].outermost);
                c.control = if signalised {
                    Control::Signal(phase_of(a))
                } else if priority_arms.contains(&a) {
                    Control::None
                } else {
                    Control::Stop
                };
                c.successors = vec![o];
                let id = layout.lanes.len();
                layout.lanes.push(c);
                layout.lanes[i].successors.push(id);
            }
        }
    }
    let n = 16;
    layout.drivable.push(
        (0..n)
            .map(|k| scale(unit(k as f32 / n as f32 * TAU), radius + 0.5))
            .collect(),
    );
    layout.junctions.push(Junction {
        centre: [0.0, 0.0],
        radius,
        green_s: rng.random_range(12.0..25.0),
        signalised,
        arms,
    });
}

/// A random layout of one of the five kinds, in a local frame (not yet rotated).
pub fn random_layout(rng: &mut impl Rng) -> Layout {
    let road = Road {
        width: rng.random_range(3.0..3.8),
        lanes_fwd: rng.random_range(1..=3),
        lanes_bwd: rng.random_range(1..=3),
    };
    let mut layout = Layout::default();
    let length: f32 = 170.0;
    match rng.random_range(0..5) {
        0 => {
            layout.kind = "straight";
            let reference: Vec<V2> = (0..=17).map(|i| [-length + 20.0 * i as f32, 0.0]).collect();
            add_road(&mut layout, &reference, &road);
            if rng.random_bool(0.5) {
                add_crosswalk(
                    &mut layout,
                    [rng.random_range(-30.0..60.0), 0.0],
                    [1.0, 0.0],
                    road.half_width(),
                );
            }
            add_parking(
                &mut layout,
                rng,
                [-length, 0.0],
                [1.0, 0.0],
                2.0 * length - 10.0,
                road.width * road.lanes_fwd as f32,
            );
        }
        1 => {
            layout.kind = "curve";
            let radius: f32 = rng.random_range(40.0..160.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let arc = 2.0 * length / radius.abs();
            let n = 60;
            let reference: Vec<V2> = (0..=n)
                .map(|i| {
                    let a = -arc / 2.0 + arc * i as f32 / n as f32;
                    [radius.abs() * a.sin(), radius * (1.0 - a.cos())]
                })
                .collect();
            add_road(&mut layout, &reference, &road);
        }
        2 => {
            layout.kind = "cross";
            let angles: Vec<f32> = (0..4)
                .map(|k| k as f32 * FRAC_PI_2 + rng.random_range(-0.15..0.15))
                .collect();
            let signalised = rng.random_bool(0.7);
            junction(&mut layout, rng, &angles, &road, signalised, &[0, 2], length);
        }
        3 => {
            layout.kind = "tee";
            let angles = [0.0, FRAC_PI_2 + rng.random_range(-0.2..0.2), PI];
            let signalised = rng.random_bool(0.3);
            junction(&mut layout, rng, &angles, &road, signalised, &[0, 2], length);
        }
        _ => {
            layout.kind = "merge";
            let main = Road {
                lanes_bwd: road.lanes_bwd,
                ..road
            };
            let before: Vec<V2> = (0..=9).map(|i| [-length + (length / 9.0) * i as f32, 0.0]).collect();
            let after: Vec<V2> = (0..=9).map(|i| [(length / 9.0) * i as f32, 0.0]).collect();
            let (fb, bb) = add_road(&mut layout, &before, &main);
            let (fa, ba) = add_road(&mut layout, &after, &main);
            for (&x, &y) in fb.iter().zip(&fa) {
                layout.lanes[x].successors.push(y);
            }
            for (&x, &y) in ba.iter().zip(&bb) {
                layout.lanes[x].successors.push(y);
            }
            // The ramp joins the outermost forward lane at x = 0 from the right.
            let outer_y = -(main.lanes_fwd as f32 - 0.5) * main.width;
            let ramp = cubic([-length, outer_y - 45.0], [1.0, 0.0], [0.0, outer_y], [1.0, 0.0], 24);
            let mut r = lane(ramp, main.width);
            r.outermost = true;
            r.control = Control::None;
            r.successors = vec![*fa.last().unwrap()];
            layout.lanes.push(r);
            // Merging vehicles yield by car following: the lane after the merge is shared.
            let taper = vec![
                [-60.0, outer_y - 6.0],
                [0.0, outer_y - 1.0],
                [0.0, outer_y + 1.0],
                [-60.0, outer_y + 1.0],
            ];
            layout.drivable.push(taper);
        }
    }
    layout
}

/// Rotates by `angle` and shifts by `by`, everything.
pub fn transform(layout: &mut Layout, angle: f32, by: V2) {
    let (c, s) = (angle.cos(), angle.sin());
    let f = |p: &mut V2| {
        let (x, y) = (p[0], p[1]);
        *p = [c * x - s * y + by[0], s * x + c * y + by[1]];
    };
    for l in &mut layout.lanes {
        l.points.iter_mut().for_each(f);
    }
    for j in &mut layout.junctions {
        f(&mut j.centre);
        for a in &mut j.arms {
            let (x, y) = (a[0], a[1]);
            *a = [c * x - s * y, s * x + c * y];
        }
    }
    for cw in &mut layout.crosswalks {
        cw.polygon.iter_mut().for_each(f);
        cw.ends.iter_mut().for_each(f);
    }
    for p in &mut layout.parking {
        p.polygon.iter_mut().for_each(f);
        for (slot, h) in &mut p.slots {
            f(slot);
            *h += angle;
        }
    }
    for d in &mut layout.drivable {
        d.iter_mut().for_each(f);
    }
}
