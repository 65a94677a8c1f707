//! The road surface between lanes and road edges, for sources whose map has
//! lane centre lines and road-edge polylines but no drivable polygons (WOMD,
//! ScenarioNet's WOMD files).
//!
//! A lane corridor covers the lane's own width; the road is often wider
//! (shoulders, parking strips, lots beside the road) and ends at a road
//! edge. Every [`STEP_M`] along a lane, a ray goes out to each side,
//! perpendicular to the lane, and stops at the first road edge it meets
//! within [`REACH_M`]: that far the surface is drivable. A side whose ray
//! meets no edge keeps the lane's half width (no edge was mapped there, so
//! nothing says the road goes on). Lanes are cut into pieces of
//! [`PIECE_M`], and a piece becomes a polygon only where the surface reaches
//! at least [`MIN_EXTRA_M`] past the corridor, so the rasterizer's few
//! drivable slots go to where they add something.

use crate::data::world::WorldLane;
use std::collections::HashMap;

/// Spacing of the rays along a lane, metres.
pub const STEP_M: f32 = 2.0;
/// Farthest a road edge is looked for from a lane's centre, metres.
pub const REACH_M: f32 = 15.0;
/// Length of the lane pieces that become polygons, metres.
pub const PIECE_M: f32 = 20.0;
/// A piece is kept where the surface reaches this far past the corridor, metres.
pub const MIN_EXTRA_M: f32 = 1.0;

/// Most ray positions along one lane (10 km at [`STEP_M`]): a lane longer
/// than that is no lane of a scenario, and its rest gets no surface.
pub const MAX_RAYS_PER_LANE: usize = 5_000;

/// Size of the buckets of the edge index, metres.
const BUCKET_M: f32 = 10.0;

/// Road-edge segments bucketed by place, for ray queries.
struct EdgeIndex {
    segments: Vec<([f32; 2], [f32; 2])>,
    buckets: HashMap<(i32, i32), Vec<usize>>,
}

impl EdgeIndex {
    fn new(edges: &[Vec<[f32; 2]>]) -> Self {
        let mut segments = Vec::new();
        let mut buckets: HashMap<(i32, i32), Vec<usize>> = HashMap::new();
        for edge in edges {
            for pair in edge.windows(2) {
                let (a, b) = (pair[0], pair[1]);
                let i = segments.len();
                segments.push((a, b));
                let (x0, x1) = (a[0].min(b[0]), a[0].max(b[0]));
                let (y0, y1) = (a[1].min(b[1]), a[1].max(b[1]));
                let (bx0, bx1) = ((x0 / BUCKET_M).floor() as i32, (x1 / BUCKET_M).floor() as i32);
                let (by0, by1) = ((y0 / BUCKET_M).floor() as i32, (y1 / BUCKET_M).floor() as i32);
                // A segment is bucketed along its whole box; one that spans more
                // than 10,000 buckets (100 km) is no road edge, and is left out.
                let spanned = (bx1 as i64 - bx0 as i64 + 1) * (by1 as i64 - by0 as i64 + 1);
                if spanned > 10_000 || !(x1 - x0).is_finite() || !(y1 - y0).is_finite() {
                    continue;
                }
                for bx in bx0..=bx1 {
                    for by in by0..=by1 {
                        buckets.entry((bx, by)).or_default().push(i);
                    }
                }
            }
        }
        Self { segments, buckets }
    }

    /// Distance along the ray from `origin` in unit direction `dir` to the
    /// first segment it crosses within `reach`.
    fn cast(&self, origin: [f32; 2], dir: [f32; 2], reach: f32) -> Option<f32> {
        let end = [origin[0] + dir[0] * reach, origin[1] + dir[1] * reach];
        let (x0, x1) = (origin[0].min(end[0]), origin[0].max(end[0]));
        let (y0, y1) = (origin[1].min(end[1]), origin[1].max(end[1]));
        let mut best: Option<f32> = None;
        let mut seen = Vec::new();
        for bx in (x0 / BUCKET_M).floor() as i32..=(x1 / BUCKET_M).floor() as i32 {
            for by in (y0 / BUCKET_M).floor() as i32..=(y1 / BUCKET_M).floor() as i32 {
                for &i in self.buckets.get(&(bx, by)).into_iter().flatten() {
                    if seen.contains(&i) {
                        continue;
                    }
                    seen.push(i);
                    let (a, b) = self.segments[i];
                    if let Some(t) = ray_hits(origin, dir, a, b) {
                        if t <= reach && best.is_none_or(|d| t < d) {
                            best = Some(t);
                        }
                    }
                }
            }
        }
        best
    }
}

/// Where the ray `origin + t·dir` (t ≥ 0) crosses segment `ab`: `t`.
fn ray_hits(origin: [f32; 2], dir: [f32; 2], a: [f32; 2], b: [f32; 2]) -> Option<f32> {
    let e = [b[0] - a[0], b[1] - a[1]];
    let denom = dir[0] * e[1] - dir[1] * e[0];
    if denom.abs() < 1e-9 {
        return None;
    }
    let w = [a[0] - origin[0], a[1] - origin[1]];
    let t = (w[0] * e[1] - w[1] * e[0]) / denom;
    let u = (w[0] * dir[1] - w[1] * dir[0]) / denom;
    (t >= 0.0 && (0.0..=1.0).contains(&u)).then_some(t)
}

/// Points every `step` metres along a polyline, its ends included, each
/// with the unit direction of its segment.
fn walk(line: &[[f32; 2]], step: f32) -> Vec<([f32; 2], [f32; 2])> {
    let mut out = Vec::new();
    let mut carry = 0.0f32;
    for pair in line.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        if len < 1e-6 {
            continue;
        }
        let dir = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let mut s = carry;
        while s < len {
            if out.len() >= MAX_RAYS_PER_LANE {
                return out;
            }
            out.push(([a[0] + dir[0] * s, a[1] + dir[1] * s], dir));
            s += step;
        }
        carry = s - len;
    }
    if let (Some(&last), Some(&(_, dir))) = (line.last(), out.last()) {
        out.push((last, dir));
    }
    out
}

/// The road surface beside each lane up to the road edges, as polygons
/// (see the module docs).
pub fn surface(lanes: &[WorldLane], edges: &[Vec<[f32; 2]>]) -> Vec<Vec<[f32; 2]>> {
    if edges.is_empty() {
        return Vec::new();
    }
    let index = EdgeIndex::new(edges);
    let per_piece = (PIECE_M / STEP_M).round().max(2.0) as usize;
    let mut polygons = Vec::new();
    for lane in lanes {
        let half = lane.width / 2.0;
        let samples = walk(&lane.centre, STEP_M);
        let reach: Vec<(f32, f32)> = samples
            .iter()
            .map(|&(p, d)| {
                let left = [-d[1], d[0]];
                let right = [d[1], -d[0]];
                let l = index.cast(p, left, REACH_M).map_or(half, |t| t.max(half));
                let r = index.cast(p, right, REACH_M).map_or(half, |t| t.max(half));
                (l, r)
            })
            .collect();
        let mut start = 0;
        while start + 1 < samples.len() {
            let end = (start + per_piece).min(samples.len() - 1);
            let piece = start..=end;
            let extra = reach[piece.clone()]
                .iter()
                .map(|&(l, r)| l.max(r) - half)
                .fold(0.0f32, f32::max);
            if extra >= MIN_EXTRA_M {
                let at = |i: usize, side: f32| {
                    let (p, d) = samples[i];
                    let off = if side > 0.0 { reach[i].0 } else { -reach[i].1 };
                    [p[0] - d[1] * off, p[1] + d[0] * off]
                };
                let mut poly: Vec<[f32; 2]> = piece.clone().map(|i| at(i, 1.0)).collect();
                poly.extend(piece.rev().map(|i| at(i, -1.0)));
                polygons.push(poly);
            }
            start = end;
        }
    }
    polygons
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_surface_reaches_the_road_edge_and_no_further() {
        // A lane along +x at y = 0, 3.8 m wide; a road edge at y = 6 on the
        // left for x in 0..18 only; none on the right.
        let lane = WorldLane {
            centre: vec![[0.0, 0.0], [40.0, 0.0]],
            width: 3.8,
            successors: vec![],
        };
        let edges = vec![vec![[0.0, 6.0], [18.0, 6.0]]];
        let polys = surface(&[lane], &edges);
        assert_eq!(polys.len(), 1, "only the first 20 m piece reaches past the corridor");
        let ys: Vec<f32> = polys[0].iter().map(|p| p[1]).collect();
        let top = ys.iter().cloned().fold(f32::MIN, f32::max);
        let bottom = ys.iter().cloned().fold(f32::MAX, f32::min);
        assert!((top - 6.0).abs() < 1e-4, "left side at the edge: {top}");
        assert!((bottom + 1.9).abs() < 1e-4, "right side at the half width: {bottom}");
        assert!(surface(&[], &edges).is_empty() && surface(&[], &[]).is_empty());
    }
}
