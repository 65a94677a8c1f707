//! CommonRoad scenarios (XML, versions 2018b to 2020a): recorded traffic
//! such as NGSIM and inD.
//!
//! - **Map**: each `lanelet` is a lane (centre line the mean of its
//!   `leftBound` and `rightBound`, which run in the driving direction;
//!   width the median distance between them; successors from `successor`)
//!   and a drivable polygon (left bound, then the right bound backwards).
//!   Lanelets of type `sidewalk` are left out; `crosswalk` lanelets are
//!   crosswalks.
//! - **Road users**: `dynamicObstacle` (or a 2018 `obstacle` whose `role` is
//!   `dynamic`) with a `rectangle` shape, its `initialState` and
//!   `trajectory` states (exact `time` step, `position` point,
//!   `orientation`). `car`, `truck`, `bus`, `taxi`, `priorityVehicle`,
//!   `motorcycle`, `parkedVehicle`, `trailer` are vehicles; `bicycle` a
//!   cyclist; `pedestrian` a pedestrian; static obstacles are left out.
//! - **Time**: `timeStepSize` on the root (0.1 s for NGSIM, 0.04 s for inD);
//!   another step than 0.1 s is resampled ([`super::resample`]).
//! - **Ego**: none is recorded (the data comes from cameras above the road),
//!   so the ego rule of [`super`] picks the egos, each with its own line of sight.

use super::{number, resample, Format, Recording};
use crate::data::world::{Class, State, WorldLane, WorldTrack};
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::Path;

/// Largest scenario file read.
pub const MAX_XML_BYTES: u64 = 256 << 20;

/// Reads one scenario file (plain or gzipped XML).
pub fn read(path: &Path) -> Result<Recording> {
    let bytes = super::read_maybe_gz(path, MAX_XML_BYTES)?;
    let text = std::str::from_utf8(&bytes).with_context(|| format!("{}: not UTF-8 text", path.display()))?;
    parse(text, &path.display().to_string()).with_context(|| format!("{}", path.display()))
}

fn child<'a, 'i>(node: roxmltree::Node<'a, 'i>, name: &str) -> Option<roxmltree::Node<'a, 'i>> {
    node.children().find(|c| c.has_tag_name(name))
}

fn text_of(node: roxmltree::Node, path: &[&str], what: &str) -> Result<f64> {
    let mut n = node;
    for name in path {
        n = child(n, name).with_context(|| format!("{what}: no <{}>", path.join("><")))?;
    }
    number(n.text().unwrap_or(""), what)
}

fn bound(lanelet: roxmltree::Node, side: &str, id: &str) -> Result<Vec<[f32; 2]>> {
    let b = child(lanelet, side).with_context(|| format!("lanelet {id}: no <{side}>"))?;
    b.children()
        .filter(|c| c.has_tag_name("point"))
        .enumerate()
        .map(|(i, p)| {
            let what = format!("lanelet {id} {side} point {i}");
            Ok([text_of(p, &["x"], &what)? as f32, text_of(p, &["y"], &what)? as f32])
        })
        .collect()
}

/// `n` points evenly spaced by arc length along a polyline.
fn even(line: &[[f32; 2]], n: usize) -> Vec<[f32; 2]> {
    let mut cum = vec![0.0f32];
    for w in line.windows(2) {
        let last = *cum.last().unwrap_or(&0.0);
        cum.push(last + (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]));
    }
    let total = *cum.last().unwrap_or(&0.0);
    (0..n)
        .map(|k| {
            let s = if n > 1 { total * k as f32 / (n - 1) as f32 } else { 0.0 };
            let i = cum.partition_point(|&c| c <= s).clamp(1, line.len().max(2) - 1);
            let (a, b) = (line[i - 1], line[i.min(line.len() - 1)]);
            let seg = cum[i.min(cum.len() - 1)] - cum[i - 1];
            let w = if seg > 1e-6 { (s - cum[i - 1]) / seg } else { 0.0 };
            [a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1])]
        })
        .collect()
}

/// A lane between two boundaries running the same way: the centre line
/// (their mean, by arc length) and the median width, within [1.5, 8] m.
pub fn lane_between(left: &[[f32; 2]], right: &[[f32; 2]]) -> Option<WorldLane> {
    if left.len() < 2 || right.len() < 2 {
        return None;
    }
    let n = left.len().max(right.len()).max(2);
    let (l, r) = (even(left, n), even(right, n));
    let centre: Vec<[f32; 2]> = l
        .iter()
        .zip(&r)
        .map(|(a, b)| [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0])
        .collect();
    let mut widths: Vec<f32> = l
        .iter()
        .zip(&r)
        .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
        .collect();
    widths.sort_by(f32::total_cmp);
    let width = widths[widths.len() / 2].clamp(1.5, 8.0);
    let length: f32 = centre
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum();
    (length > 0.1 && centre.iter().flatten().all(|v| v.is_finite())).then_some(WorldLane {
        centre,
        width,
        successors: vec![],
    })
}

fn class_of(kind: &str) -> Option<Class> {
    match kind {
        "car" | "truck" | "bus" | "taxi" | "priorityVehicle" | "motorcycle" | "parkedVehicle" | "trailer" => {
            Some(Class::Vehicle)
        }
        "bicycle" => Some(Class::Cyclist),
        "pedestrian" => Some(Class::Pedestrian),
        _ => None,
    }
}

/// The dataset a scenario comes from, by its `source` attribute or its id.
fn dataset_of(source: &str, id: &str) -> &'static str {
    if source.contains("inD") || id.starts_with("DEU_AAH") {
        "ind"
    } else if source.contains("NGSIM") {
        "ngsim"
    } else {
        "commonroad"
    }
}

/// Parses a scenario's XML text.
pub fn parse(text: &str, source: &str) -> Result<Recording> {
    let doc = roxmltree::Document::parse(text).context("not XML")?;
    let root = doc.root_element();
    if !root.has_tag_name("commonRoad") {
        bail!("the root element is <{}>, not <commonRoad>", root.tag_name().name());
    }
    let dt = number(root.attribute("timeStepSize").unwrap_or(""), "commonRoad timeStepSize")?;
    if !(dt > 0.0 && dt <= 1.0) {
        bail!("commonRoad timeStepSize {dt} s is not a time step");
    }
    let scenario = root
        .attribute("benchmarkID")
        .or_else(|| root.attribute("id"))
        .unwrap_or("unnamed")
        .to_string();

    let mut lanes = Vec::new();
    let mut ids: HashMap<String, usize> = HashMap::new();
    let mut successors: Vec<Vec<String>> = Vec::new();
    let (mut crosswalks, mut drivable) = (Vec::new(), Vec::new());
    for lanelet in root.children().filter(|c| c.has_tag_name("lanelet")) {
        let id = lanelet.attribute("id").unwrap_or("?").to_string();
        let left = bound(lanelet, "leftBound", &id)?;
        let right = bound(lanelet, "rightBound", &id)?;
        let types: Vec<&str> = lanelet
            .children()
            .filter(|c| c.has_tag_name("laneletType"))
            .filter_map(|c| c.text())
            .map(str::trim)
            .collect();
        let mut polygon = left.clone();
        polygon.extend(right.iter().rev());
        if types.contains(&"sidewalk") {
            continue;
        }
        if types.contains(&"crosswalk") {
            if polygon.len() >= 3 {
                crosswalks.push(polygon);
            }
            continue;
        }
        let Some(lane) = lane_between(&left, &right) else {
            continue;
        };
        if polygon.len() >= 3 {
            drivable.push(polygon);
        }
        ids.insert(id, lanes.len());
        successors.push(
            lanelet
                .children()
                .filter(|c| c.has_tag_name("successor"))
                .filter_map(|c| c.attribute("ref").map(str::to_string))
                .collect(),
        );
        lanes.push(lane);
    }
    for (lane, next) in lanes.iter_mut().zip(successors) {
        lane.successors = next.iter().filter_map(|s| ids.get(s).copied()).collect();
    }

    let mut raw = Vec::new();
    let mut last_time = 0i64;
    for ob in root.children().filter(|c| {
        c.has_tag_name("dynamicObstacle")
            || (c.has_tag_name("obstacle")
                && child(*c, "role").and_then(|r| r.text()).map(str::trim) == Some("dynamic"))
    }) {
        let id_text = ob.attribute("id").unwrap_or("?");
        let id: i64 = id_text
            .parse()
            .with_context(|| format!("obstacle id `{id_text}` is not an integer"))?;
        let what = |s: &str| format!("obstacle {id} {s}");
        let kind = child(ob, "type").and_then(|t| t.text()).unwrap_or("").trim();
        let Some(class) = class_of(kind) else { continue };
        let Some(rect) = child(ob, "shape").and_then(|s| child(s, "rectangle")) else {
            continue; // circles and polygons: no box to draw
        };
        let length = text_of(rect, &["length"], &what("length"))? as f32;
        let width = text_of(rect, &["width"], &what("width"))? as f32;
        let mut states: Vec<(i64, State)> = Vec::new();
        let initial = child(ob, "initialState").with_context(|| what("has no <initialState>"))?;
        let trajectory = child(ob, "trajectory")
            .into_iter()
            .flat_map(|t| t.children().filter(|c| c.has_tag_name("state")));
        for st in std::iter::once(initial).chain(trajectory) {
            let Some(time) = child(st, "time").and_then(|t| child(t, "exact")) else {
                continue; // an interval, not a recorded step
            };
            let step = number(time.text().unwrap_or(""), &what("time"))?;
            let Some(point) = child(st, "position").and_then(|p| child(p, "point")) else {
                continue;
            };
            let Some(heading) = child(st, "orientation").and_then(|o| child(o, "exact")) else {
                continue;
            };
            let s = State {
                x: text_of(point, &["x"], &what("x"))? as f32,
                y: text_of(point, &["y"], &what("y"))? as f32,
                heading: eomap::geometry::wrap_angle(number(heading.text().unwrap_or(""), &what("orientation"))? as f32),
            };
            if !(0.0..=1e7).contains(&step) || step.fract() != 0.0 {
                bail!("{}: {step} is not a time step", what("time"));
            }
            states.push((step as i64, s));
        }
        states.sort_by_key(|s| s.0);
        last_time = last_time.max(states.last().map_or(0, |s| s.0));
        raw.push((id, class, length, width, states));
    }
    let duration = last_time as f64 * dt;
    let steps = (duration / 0.1 + 1e-6).floor() as usize + 1;
    let resampled = (dt - 0.1).abs() > 1e-9;
    let tracks = raw
        .into_iter()
        .filter(|r| r.2 > 0.0 && r.3 > 0.0)
        .map(|(id, class, length, width, states)| {
            let states = if resampled {
                let times: Vec<f64> = states.iter().map(|s| s.0 as f64 * dt).collect();
                let values: Vec<Option<State>> = states.iter().map(|s| Some(s.1)).collect();
                resample(&times, &values, 0.0, steps, dt)
            } else {
                let mut out = vec![None; steps];
                for (t, s) in states {
                    if let Some(slot) = out.get_mut(t as usize) {
                        *slot = Some(s);
                    }
                }
                out
            };
            WorldTrack {
                id,
                class,
                length,
                width,
                states,
                hidden: Vec::new(),
            }
        })
        .collect();
    Ok(Recording {
        dataset: dataset_of(root.attribute("source").unwrap_or(""), &scenario).into(),
        format: Format::Commonroad,
        scenario,
        source: source.to_string(),
        lanes,
        crosswalks,
        drivable,
        tracks,
        recorded_ego: None,
        interpolated: false,
        resampled_from_s: resampled.then_some(dt as f32),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lane_between_its_bounds() {
        let lane = lane_between(&[[0.0, 2.0], [10.0, 2.0]], &[[0.0, -1.5], [5.0, -1.5], [10.0, -1.5]]).unwrap();
        assert_eq!(lane.centre.len(), 3);
        assert!((lane.centre[1][0] - 5.0).abs() < 1e-5 && (lane.centre[1][1] - 0.25).abs() < 1e-5);
        assert!((lane.width - 3.5).abs() < 1e-5);
    }

    #[test]
    fn bad_xml_is_named() {
        let err = |t: &str| format!("{:#}", parse(t, "test").unwrap_err());
        assert!(err("<a/>").contains("not <commonRoad>"));
        assert!(err("<commonRoad/>").contains("timeStepSize"));
        let bad = r#"<commonRoad timeStepSize="0.1"><lanelet id="4"><leftBound><point><x>1</x><y>z</y></point></leftBound></lanelet></commonRoad>"#;
        assert!(err(bad).contains("lanelet 4 leftBound point 0"), "{}", err(bad));
    }
}
