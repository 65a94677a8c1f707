//! Line charts drawn by `plotters`: real axes, ticks and a legend, as PNG
//! (through [`super::Image`]) or SVG. The font is egui's bundled Ubuntu
//! Light (`epaint_default_fonts`), registered once, so no system font is
//! looked for.

use super::Image;
use anyhow::{anyhow, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::ops::Range;

/// One line of a chart, with an optional marked point (an operating point).
#[derive(Clone, Debug, Default)]
pub struct Series {
    /// The legend's text.
    pub label: String,
    /// The line's points, drawn in order.
    pub points: Vec<(f64, f64)>,
    /// A point drawn as a filled square.
    pub marked: Option<(f64, f64)>,
}

/// A chart of one panel.
#[derive(Clone, Debug, Default)]
pub struct Chart {
    /// Above the panel.
    pub title: String,
    /// Under the x axis.
    pub x_label: String,
    /// Beside the y axis.
    pub y_label: String,
    /// The x axis.
    pub x_range: Range<f64>,
    /// The y axis.
    pub y_range: Range<f64>,
    /// A logarithmic y axis (its range must be above 0).
    pub log_y: bool,
    /// The lines, coloured in order.
    pub series: Vec<Series>,
}

const FONT: &str = "sans-serif";

/// The palette lines take in order (matplotlib's `tab10`, then grey).
const COLOURS: [RGBColor; 11] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(23, 190, 207),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(0, 0, 0),
    RGBColor(127, 127, 127),
];

fn register_font() -> Result<()> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT).is_ok()
    });
    ok.then_some(()).ok_or_else(|| anyhow!("the chart font does not load"))
}

/// Charts side by side as one PNG, each panel `panel` pixels.
pub fn png(charts: &[Chart], panel: (u32, u32)) -> Result<Image> {
    register_font()?;
    let (w, h) = (panel.0 * charts.len().max(1) as u32, panel.1);
    let mut rgb = vec![0u8; 3 * (w * h) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        draw_all(&root, charts)?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    Ok(Image {
        width: w as usize,
        height: h as usize,
        rgb,
    })
}

/// Charts side by side as one SVG document.
pub fn svg(charts: &[Chart], panel: (u32, u32)) -> Result<String> {
    register_font()?;
    let mut out = String::new();
    {
        let size = (panel.0 * charts.len().max(1) as u32, panel.1);
        let root = SVGBackend::with_string(&mut out, size).into_drawing_area();
        draw_all(&root, charts)?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    Ok(out)
}

fn draw_all<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, charts: &[Chart]) -> Result<()> {
    root.fill(&WHITE).map_err(|e| anyhow!("{e:?}"))?;
    let panels = root.split_evenly((1, charts.len().max(1)));
    for (area, chart) in panels.iter().zip(charts) {
        if chart.log_y {
            draw(area, chart, chart.x_range.clone(), (chart.y_range.clone()).log_scale())?;
        } else {
            draw(area, chart, chart.x_range.clone(), chart.y_range.clone())?;
        }
    }
    Ok(())
}

fn draw<DB: DrawingBackend, Y>(area: &DrawingArea<DB, Shift>, chart: &Chart, x: Range<f64>, y: Y) -> Result<()>
where
    Y: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
    <Y as plotters::coord::ranged1d::AsRangedCoord>::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
    let mut c = ChartBuilder::on(area)
        .caption(&chart.title, (FONT, 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(x, y)
        .map_err(err)?;
    c.configure_mesh()
        .x_desc(&chart.x_label)
        .y_desc(&chart.y_label)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(err)?;
    let within = |v: f64, r: &Range<f64>| r.start <= v && v <= r.end;
    let inside = |&(px, py): &(f64, f64)| within(px, &chart.x_range) && within(py, &chart.y_range);
    for (k, s) in chart.series.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        let style = ShapeStyle::from(&colour).stroke_width(2);
        // Only what lies inside the axes: a clamped point would draw a false edge.
        let points: Vec<(f64, f64)> = s.points.iter().copied().filter(inside).collect();
        c.draw_series(LineSeries::new(points, style))
            .map_err(err)?
            .label(&s.label)
            .legend(move |(lx, ly)| PathElement::new(vec![(lx, ly), (lx + 20, ly)], style));
        if let Some(m) = s.marked.filter(inside) {
            let square = EmptyElement::at(m) + Rectangle::new([(-5, -5), (5, 5)], colour.filled());
            c.draw_series(std::iter::once(square)).map_err(err)?;
        }
    }
    if chart.series.iter().any(|s| !s.label.is_empty()) {
        c.configure_series_labels()
            .label_font((FONT, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chart() -> Chart {
        Chart {
            title: "MR + j".into(),
            x_label: "aggressiveness".into(),
            y_label: "MR %".into(),
            x_range: 0.0..16.0,
            y_range: 0.05..20.0,
            log_y: true,
            series: vec![Series {
                label: "int8+cm".into(),
                points: (0..16).map(|x| (x as f64, 10.0 / (1.0 + x as f64))).collect(),
                marked: Some((3.0, 2.5)),
            }],
        }
    }

    #[test]
    fn a_chart_draws_to_png_and_svg_with_its_text() {
        let img = png(&[chart(), chart()], (400, 300)).unwrap();
        assert_eq!((img.width, img.height), (800, 300));
        // Something other than the white background was drawn.
        assert!(img.rgb.iter().any(|&p| p < 100));
        let svg = svg(&[chart()], (400, 300)).unwrap();
        // The legend keeps every character (the old glyph font lost `+` and `j`).
        assert!(svg.contains("int8+cm") && svg.contains("MR + j"), "{svg}");
    }
}
