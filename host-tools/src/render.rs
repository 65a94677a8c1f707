//! PNG pictures: the input raster coloured like the nuScenes rasters, the
//! ground truth and predictions as a colour map with a legend in seconds,
//! and the unseen vehicles outlined; line charts in [`chart`] (`plotters`).

pub mod chart;

use anyhow::Result;
use eomap::channel;
use eomap::geometry::{CELLS, DT, GRID, T};
use std::path::Path;

/// Pixels per cell.
pub const SCALE: usize = 4;
const PANEL: usize = GRID * SCALE;
const GAP: usize = 8;
const LEGEND_H: usize = 28;

/// An RGB image.
#[derive(Clone, Debug)]
pub struct Image {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// RGB bytes, row-major.
    pub rgb: Vec<u8>,
}

impl Image {
    /// A blank image of `colour`.
    pub fn new(width: usize, height: usize, colour: [u8; 3]) -> Self {
        Self {
            width,
            height,
            rgb: colour.repeat(width * height),
        }
    }

    fn put(&mut self, x: usize, y: usize, c: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = 3 * (y * self.width + x);
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    fn fill(&mut self, x: usize, y: usize, w: usize, h: usize, c: [u8; 3]) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.put(xx, yy, c);
            }
        }
    }

    /// A 2-pixel line from `a` to `b`.
    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), c: [u8; 3]) {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            self.fill(x as usize, y as usize, 2, 2, c);
        }
    }

    /// Writes a PNG, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::io::write_atomic(path, |w| self.write_png(w))
    }

    /// Encodes the image as PNG into `w`.
    pub fn write_png(&self, w: &mut impl std::io::Write) -> Result<()> {
        let mut enc = png::Encoder::new(w, self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header()?;
        writer.write_image_data(&self.rgb)?;
        writer.finish()?;
        Ok(())
    }

    /// Draws text in a 3x5 pixel font scaled by `s` (digits, `.`, `s`, `-` and letters used in labels).
    pub fn text(&mut self, x: usize, y: usize, s: usize, text: &str, c: [u8; 3]) {
        for (k, ch) in text.chars().enumerate() {
            let glyph = glyph(ch);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..3 {
                    if bits & (4 >> col) != 0 {
                        self.fill(x + k * 4 * s + col * s, y + row * s, s, s, c);
                    }
                }
            }
        }
    }
}

fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_lowercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        's' => [3, 4, 2, 1, 6],
        'a' => [2, 5, 7, 5, 5],
        'c' => [3, 4, 4, 4, 3],
        'e' => [7, 4, 6, 4, 7],
        'f' => [7, 4, 6, 4, 4],
        'h' => [5, 5, 7, 5, 5],
        'i' => [7, 2, 2, 2, 7],
        'l' => [4, 4, 4, 4, 7],
        'm' => [5, 7, 7, 5, 5],
        'n' => [6, 5, 5, 5, 5],
        'o' => [2, 5, 5, 5, 2],
        'p' => [6, 5, 6, 4, 4],
        'r' => [6, 5, 6, 5, 5],
        't' => [7, 2, 2, 2, 2],
        'u' => [5, 5, 5, 5, 7],
        'v' => [5, 5, 5, 5, 2],
        'y' => [5, 5, 2, 2, 2],
        'b' => [6, 5, 6, 5, 6],
        'd' => [6, 5, 5, 5, 6],
        'g' => [7, 4, 5, 5, 7],
        'k' => [5, 5, 6, 5, 5],
        'w' => [5, 5, 7, 7, 5],
        'x' => [5, 5, 2, 5, 5],
        'z' => [7, 1, 2, 4, 7],
        '%' => [5, 1, 2, 4, 5],
        '(' => [1, 2, 2, 2, 1],
        ')' => [4, 2, 2, 2, 4],
        '<' => [1, 2, 4, 2, 1],
        '=' => [0, 7, 0, 7, 0],
        '/' => [1, 1, 2, 4, 4],
        'q' => [7, 5, 5, 7, 1],
        ',' => [0, 0, 0, 2, 4],
        ':' => [0, 2, 0, 2, 0],
        '+' => [0, 2, 7, 2, 0],
        'j' => [1, 1, 1, 5, 2],
        _ => [0; 5],
    }
}

fn hsv(h: f32, s: f32, v: f32) -> [u8; 3] {
    let h = h.rem_euclid(1.0) * 6.0;
    let i = h.floor() as i32;
    let f = h - i as f32;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    let (r, g, b) = match i {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

fn blend(base: [u8; 3], top: [u8; 3], alpha: f32) -> [u8; 3] {
    let mix = |a: u8, b: u8| (a as f32 * (1.0 - alpha) + b as f32 * alpha) as u8;
    [mix(base[0], top[0]), mix(base[1], top[1]), mix(base[2], top[2])]
}

/// Colour of the input raster at one cell.
pub fn input_colour(input: &[i8], cell: usize) -> [u8; 3] {
    let v = |ch: usize| input[ch * CELLS + cell];
    let mut c = [20, 20, 20];
    if v(channel::DRIVABLE) > 0 {
        c = [235, 235, 235];
    }
    let (cos, sin) = (v(channel::LANE_COS) as f32, v(channel::LANE_SIN) as f32);
    if cos != 0.0 || sin != 0.0 {
        c = blend(c, hsv(sin.atan2(cos) / std::f32::consts::TAU, 0.55, 0.95), 0.7);
    }
    if v(channel::CROSSWALK) > 0 {
        c = blend(c, [120, 120, 160], 0.6);
    }
    for (ch, colour) in [
        (channel::VEHICLES, [255, 210, 0]),
        (channel::VULNERABLE, [255, 120, 0]),
        (channel::EGO, [230, 0, 0]),
    ] {
        let a = v(ch);
        if a > 0 {
            c = blend(c, colour, a as f32 / 127.0);
        }
    }
    c
}

/// Colour of an EOM value (U5F3 bits): black for 0, red (soon) to blue (late), white for free.
pub fn eom_colour(bits: u8) -> [u8; 3] {
    let horizon = (T * 8) as u8;
    if bits == 0 {
        [0, 0, 0]
    } else if bits >= horizon {
        [255, 255, 255]
    } else {
        hsv(0.68 * bits as f32 / horizon as f32, 0.9, 0.95)
    }
}

fn outline_unseen(img: &mut Image, x0: usize, unseen: &[u8]) {
    let at = |r: isize, c: isize| {
        r >= 0 && c >= 0 && r < GRID as isize && c < GRID as isize && unseen[r as usize * GRID + c as usize] != 0
    };
    for r in 0..GRID as isize {
        for c in 0..GRID as isize {
            if at(r, c) && !(at(r - 1, c) && at(r + 1, c) && at(r, c - 1) && at(r, c + 1)) {
                img.fill(
                    x0 + c as usize * SCALE,
                    r as usize * SCALE + 14,
                    SCALE,
                    SCALE,
                    [255, 0, 255],
                );
            }
        }
    }
}

/// One picture: input, truth, then each named prediction; unseen vehicles outlined in magenta on every map.
pub fn sample_picture(input: &[i8], eom_steps: &[u8], unseen: &[u8], predictions: &[(&str, Vec<u8>)]) -> Image {
    let panels = 2 + predictions.len();
    let width = panels * PANEL + (panels + 1) * GAP;
    let height = 14 + PANEL + GAP + LEGEND_H;
    let mut img = Image::new(width, height, [60, 60, 60]);
    let truth_bits: Vec<u8> = eom_steps.iter().map(|e| e * 8).collect();
    let mut maps: Vec<(&str, &[u8])> = vec![("truth", &truth_bits)];
    maps.extend(predictions.iter().map(|(n, p)| (*n, p.as_slice())));
    let x_of = |k: usize| GAP + k * (PANEL + GAP);
    img.text(x_of(0), 2, 2, "input", [255, 255, 255]);
    for cell in 0..CELLS {
        let (r, c) = (cell / GRID, cell % GRID);
        img.fill(
            x_of(0) + c * SCALE,
            14 + r * SCALE,
            SCALE,
            SCALE,
            input_colour(input, cell),
        );
    }
    for (k, (name, bits)) in maps.iter().enumerate() {
        let x0 = x_of(k + 1);
        img.text(x0, 2, 2, name, [255, 255, 255]);
        for cell in 0..CELLS {
            let (r, c) = (cell / GRID, cell % GRID);
            img.fill(x0 + c * SCALE, 14 + r * SCALE, SCALE, SCALE, eom_colour(bits[cell]));
        }
        outline_unseen(&mut img, x0, unseen);
    }
    // Legend: 0 .. 3 s.
    let y = 14 + PANEL + GAP;
    let bar_w = PANEL;
    let x0 = x_of(1);
    for x in 0..bar_w {
        let bits = ((x as f32 / bar_w as f32) * (T * 8) as f32) as u8;
        img.fill(x0 + x, y, 1, 10, eom_colour(bits.max(1)));
    }
    img.fill(x0 + bar_w + 4, y, 10, 10, eom_colour((T * 8) as u8));
    for s in 0..=3 {
        let x = x0 + (s as f32 / (T as f32 * DT) * bar_w as f32) as usize;
        img.text(
            x.saturating_sub(2).min(x0 + bar_w - 8),
            y + 13,
            2,
            &format!("{s}s"),
            [255, 255, 255],
        );
    }
    img.text(x0 + bar_w + 18, y, 2, "free", [255, 255, 255]);
    img
}

#[cfg(test)]
mod tests {
    use super::glyph;

    #[test]
    fn every_letter_digit_and_sign_of_the_labels_has_a_glyph() {
        // Curve names such as `oracle+rate` and `int8+cm`, axis labels, units.
        for c in ('a'..='z').chain('0'..='9').chain("+-.%()<=/,:".chars()) {
            assert_ne!(glyph(c), [0; 5], "{c:?} draws nothing");
        }
        assert_eq!(glyph(' '), [0; 5]);
    }
}
