//! The frontier's picture.

use super::points::{pareto, Curve};

/// MR (log scale) against aggressiveness, one curve per method (its
/// validation envelope), each shipped point a filled square.
pub fn plot(curves: &[Curve]) -> crate::render::Image {
    use crate::render::Image;
    // One per curve of `eomap frontier --float --int8 --floor --oracle`.
    const COLOURS: [[u8; 3]; 11] = [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [23, 190, 207],
        [227, 119, 194],
        [188, 189, 34],
        [0, 0, 0],
        [127, 127, 127],
    ];
    let (w, h, left, top) = (900.0, 560.0, 70.0, 30.0);
    let mut img = Image::new(1000, 650, [255, 255, 255]);
    let (a_max, mr_lo, mr_hi) = (16.0f64, 0.05f64, 20.0f64);
    let x = |a: f64| left + a.clamp(0.0, a_max) / a_max * w;
    let y = |mr: f64| top + (mr_hi.log10() - mr.clamp(mr_lo, mr_hi).log10()) / (mr_hi.log10() - mr_lo.log10()) * h;
    // Axes and grid.
    img.line((left, top + h), (left + w, top + h), [0, 0, 0]);
    img.line((left, top), (left, top + h), [0, 0, 0]);
    for a in (0..=16).step_by(2) {
        let xa = x(a as f64);
        img.line((xa, top + h), (xa, top + h + 5.0), [0, 0, 0]);
        img.text(xa as usize - 4, (top + h + 10.0) as usize, 2, &a.to_string(), [0, 0, 0]);
    }
    for mr in [0.1, 0.3, 1.0, 3.0, 10.0] {
        let ym = y(mr);
        img.line((left - 5.0, ym), (left + w, ym), [220, 220, 220]);
        img.text(8, ym as usize - 6, 2, &format!("{mr}"), [0, 0, 0]);
    }
    img.text(
        (left + w / 2.0) as usize - 80,
        (top + h + 34.0) as usize,
        2,
        "aggressiveness",
        [0, 0, 0],
    );
    img.text(
        8,
        6,
        2,
        "MR % (log scale), on validation; squares: as shipped",
        [0, 0, 0],
    );
    for (k, c) in curves.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        // Only what lies inside the axes: a clamped point would draw a false edge.
        let front: Vec<(f64, f64)> = pareto(&c.points)
            .into_iter()
            .filter(|&(a, mr)| a <= a_max && (mr_lo..=mr_hi).contains(&mr))
            .collect();
        for pair in front.windows(2) {
            img.line((x(pair[0].0), y(pair[0].1)), (x(pair[1].0), y(pair[1].1)), colour);
        }
        if let Some(shipped) = &c.shipped {
            let (sx, sy) = (x(shipped.val.aggressiveness), y(shipped.val.mr));
            for d in -4..=4 {
                img.line((sx - 4.0, sy + d as f64), (sx + 4.0, sy + d as f64), colour);
            }
        }
        let ly = top + 10.0 + 22.0 * k as f64;
        img.line((left + w - 150.0, ly + 6.0), (left + w - 120.0, ly + 6.0), colour);
        img.text(
            (left + w - 112.0) as usize,
            ly as usize,
            2,
            &c.method.to_uppercase(),
            colour,
        );
    }
    img
}
