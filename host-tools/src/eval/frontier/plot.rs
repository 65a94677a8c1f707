//! The frontier's picture: MR (log scale) against aggressiveness, one line
//! per method (its validation envelope, [`pareto`]), each shipped point a
//! filled square.

use super::points::{pareto, Curve};
use crate::render::chart::{self, Chart, Series};
use crate::render::Image;
use anyhow::Result;

/// Pixels of the picture.
const SIZE: (u32, u32) = (1000, 650);

/// The chart of `curves`.
pub fn chart(curves: &[Curve]) -> Chart {
    Chart {
        title: "MR against aggressiveness, on validation (squares: as shipped)".into(),
        x_label: "aggressiveness".into(),
        y_label: "MR % (log scale)".into(),
        x_range: 0.0..16.0,
        y_range: 0.05..20.0,
        log_y: true,
        series: curves
            .iter()
            .map(|c| Series {
                label: c.method.to_uppercase(),
                points: pareto(&c.points),
                marked: c.shipped.as_ref().map(|p| (p.val.aggressiveness, p.val.mr)),
            })
            .collect(),
    }
}

/// The picture as PNG.
pub fn plot(curves: &[Curve]) -> Result<Image> {
    chart::png(&[chart(curves)], SIZE)
}

/// The picture as SVG.
pub fn plot_svg(curves: &[Curve]) -> Result<String> {
    chart::svg(&[chart(curves)], SIZE)
}
