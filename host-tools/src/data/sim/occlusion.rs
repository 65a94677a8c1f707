//! What the car cannot see: road users hidden behind others.
//!
//! The simulator knows every road user; a car's sensors do not see the one
//! behind a truck. [`hide_occluded`] marks, at every step the ego drives,
//! each other road user whose box is hidden from the ego: no straight line
//! from the ego's centre to the box's centre or to any of its corners misses
//! every third road user's box (parked vehicles, pedestrians and cyclists
//! block the view too). A hidden road user stays in the ground truth but not
//! in the car's scene, so a vehicle hidden through the whole history is an
//! unseen vehicle, as `DESIGN.md` defines it, "behind a truck" as well as
//! beyond the region's edge. The map (buildings) blocks nothing: the
//! simulator has none.

use crate::data::world::{State, WorldScene};

/// A road user's box at one step: centre, unit heading and half sizes.
#[derive(Clone, Copy, Debug)]
struct Footprint {
    centre: [f32; 2],
    axis: [f32; 2],
    half_length: f32,
    half_width: f32,
}

impl Footprint {
    fn new(state: State, length: f32, width: f32) -> Self {
        Self {
            centre: [state.x, state.y],
            axis: [state.heading.cos(), state.heading.sin()],
            half_length: length / 2.0,
            half_width: width / 2.0,
        }
    }

    /// The centre and the four corners.
    fn sight_points(&self) -> [[f32; 2]; 5] {
        let [c, a] = [self.centre, self.axis];
        let l = [a[0] * self.half_length, a[1] * self.half_length];
        let w = [-a[1] * self.half_width, a[0] * self.half_width];
        let at = |sl: f32, sw: f32| [c[0] + sl * l[0] + sw * w[0], c[1] + sl * l[1] + sw * w[1]];
        [c, at(1.0, 1.0), at(1.0, -1.0), at(-1.0, 1.0), at(-1.0, -1.0)]
    }

    /// Point `p` in the box's own frame (x along its heading).
    fn local(&self, p: [f32; 2]) -> [f32; 2] {
        let d = [p[0] - self.centre[0], p[1] - self.centre[1]];
        let a = self.axis;
        [d[0] * a[0] + d[1] * a[1], -d[0] * a[1] + d[1] * a[0]]
    }

    /// Whether the segment `from`-`to` passes through the box (Liang-Barsky
    /// clipping against the box's two slabs, in the box's frame).
    fn blocks(&self, from: [f32; 2], to: [f32; 2]) -> bool {
        let (p, q) = (self.local(from), self.local(to));
        let d = [q[0] - p[0], q[1] - p[1]];
        let (mut t_in, mut t_out) = (0.0_f32, 1.0_f32);
        for (axis, half) in [(0, self.half_length), (1, self.half_width)] {
            if d[axis].abs() < 1e-9 {
                if p[axis].abs() > half {
                    return false;
                }
                continue;
            }
            let (mut t0, mut t1) = ((-half - p[axis]) / d[axis], (half - p[axis]) / d[axis]);
            if t0 > t1 {
                std::mem::swap(&mut t0, &mut t1);
            }
            t_in = t_in.max(t0);
            t_out = t_out.min(t1);
            if t_in > t_out {
                return false;
            }
        }
        true
    }
}

/// Road users farther than this from the ego are never drawn (the region's
/// half diagonal is 35.4 m), so their visibility is not worked out.
const SIGHT_RANGE_M: f32 = 60.0;

/// Marks every road user hidden from the ego at each step the ego has a
/// state (`WorldTrack::hidden`); the ego itself is never hidden.
pub fn hide_occluded(scene: &mut WorldScene) {
    let steps = scene.steps();
    let ego = scene.ego;
    let mut hidden: Vec<Vec<bool>> = scene.tracks.iter().map(|t| vec![false; t.states.len()]).collect();
    let mut near: Vec<(usize, Footprint)> = Vec::new();
    for step in 0..steps {
        let Some(eye) = scene.tracks.get(ego).and_then(|t| t.at(step)) else {
            continue;
        };
        let eye = [eye.x, eye.y];
        near.clear();
        near.extend(scene.tracks.iter().enumerate().filter_map(|(i, t)| {
            let s = t.at(step).filter(|_| i != ego)?;
            ((s.x - eye[0]).hypot(s.y - eye[1]) <= SIGHT_RANGE_M).then(|| (i, Footprint::new(s, t.length, t.width)))
        }));
        for &(i, target) in &near {
            let seen = target
                .sight_points()
                .iter()
                .any(|&p| near.iter().all(|&(j, other)| j == i || !other.blocks(eye, p)));
            if let Some(flag) = hidden.get_mut(i).and_then(|h| h.get_mut(step)).filter(|_| !seen) {
                *flag = true;
            }
        }
    }
    for (track, flags) in scene.tracks.iter_mut().zip(hidden) {
        track.hidden = if flags.contains(&true) { flags } else { Vec::new() };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::world::{Class, WorldTrack};

    fn track(id: i64, length: f32, width: f32, at: [f32; 2]) -> WorldTrack {
        WorldTrack {
            id,
            class: Class::Vehicle,
            length,
            width,
            states: vec![
                Some(State {
                    x: at[0],
                    y: at[1],
                    heading: 0.0,
                });
                2
            ],
            hidden: Vec::new(),
        }
    }

    fn scene(tracks: Vec<WorldTrack>) -> WorldScene {
        WorldScene {
            vehicle_arrival_rate: None,
            origin: None,
            id: "occlusion".into(),
            source: "test".into(),
            lanes: vec![],
            crosswalks: vec![],
            drivable: vec![],
            tracks,
            ego: 0,
        }
    }

    #[test]
    fn a_car_behind_a_truck_is_hidden_and_one_beside_it_is_not() {
        let mut s = scene(vec![
            track(0, 4.6, 1.9, [0.0, 0.0]),   // ego
            track(1, 12.0, 2.5, [15.0, 0.0]), // truck ahead
            track(2, 4.5, 1.8, [30.0, 0.0]),  // car straight behind the truck
            track(3, 4.5, 1.8, [30.0, 8.0]),  // car in a lane beside, in clear view
            track(4, 4.5, 1.8, [-30.0, 0.0]), // car behind the ego: nothing between
        ]);
        hide_occluded(&mut s);
        let hidden: Vec<bool> = s.tracks.iter().map(|t| t.observed(0).is_none()).collect();
        assert_eq!(hidden, [false, false, true, false, false]);
        assert_eq!(s.tracks[2].hidden, [true, true]);
        assert!(s.tracks[1].hidden.is_empty(), "nothing hidden writes no list");
        // Still the truth.
        assert!(s.tracks[2].at(0).is_some());
    }

    #[test]
    fn a_corner_in_view_is_enough() {
        // The truck hides the car's centre and its left corners; its outer
        // corners are in view past the truck's side.
        let mut s = scene(vec![
            track(0, 4.6, 1.9, [0.0, 0.0]),
            track(1, 10.0, 2.5, [15.0, 0.0]),
            track(2, 4.5, 1.8, [30.0, -3.0]),
        ]);
        let centre_hidden = s.tracks[1]
            .at(0)
            .map(|t| Footprint::new(t, 10.0, 2.5).blocks([0.0, 0.0], [30.0, -3.0]));
        assert_eq!(centre_hidden, Some(true));
        hide_occluded(&mut s);
        assert!(s.tracks[2].observed(0).is_some());
    }

    #[test]
    fn segment_box_test() {
        let b = Footprint::new(
            State {
                x: 0.0,
                y: 0.0,
                heading: std::f32::consts::FRAC_PI_4,
            },
            4.0,
            2.0,
        );
        assert!(b.blocks([-5.0, 0.0], [5.0, 0.0]));
        assert!(!b.blocks([-5.0, 3.0], [5.0, 3.0]));
        assert!(!b.blocks([-5.0, 0.0], [-3.0, 0.0]), "the segment ends before the box");
        assert!(b.blocks([0.1, 0.1], [0.2, 0.2]), "inside");
    }
}
