//! Scenes in world coordinates: what the simulator writes and the importers
//! produce, and what users bring from their own logs.
//!
//! ## File format: JSON lines
//! One [`WorldScene`] per line. Coordinates are metres in any fixed world
//! frame, headings radians counter-clockwise from +x, tracks sampled at 10 Hz
//! (`DT` = 0.1 s) on a common clock: `states[i]` is time `i · 0.1 s`, `null`
//! where the object was not observed.
//!
//! ```json
//! {"id":"sim-7-3","source":"simulate seed 7",
//!  "lanes":[{"centre":[[0,0],[50,0]],"width":3.5,"successors":[1]}],
//!  "crosswalks":[[[10,-4],[14,-4],[14,4],[10,4]]],
//!  "drivable":[],
//!  "tracks":[{"id":0,"class":"vehicle","length":4.6,"width":1.9,
//!             "states":[{"x":0,"y":0,"heading":0}, null]}],
//!  "ego":0}
//! ```
//!
//! `class` is `vehicle`, `pedestrian` or `cyclist`; `ego` is the index of the
//! self-driving car's track. `successors` (lane indices) is optional. A track
//! may also carry `"hidden":[false,true,...]`, one flag per state: the object
//! was there (its state is the truth, and counts in the ground truth) but the
//! car could not see it, so the car's scene leaves it out at that step. The
//! simulator writes it with `--occlusion`; a missing list hides nothing.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, Write};
use std::path::Path;

/// An agent's state at one time step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// World x, metres.
    pub x: f32,
    /// World y, metres.
    pub y: f32,
    /// Heading, radians counter-clockwise from +x.
    pub heading: f32,
}

/// Road-user class, as in the scene files.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Class {
    /// Cars, vans, trucks, buses.
    Vehicle,
    /// People on foot.
    Pedestrian,
    /// Bicycles.
    Cyclist,
}

impl From<Class> for eomap::scene::AgentClass {
    fn from(c: Class) -> Self {
        match c {
            Class::Vehicle => Self::Vehicle,
            Class::Pedestrian => Self::Pedestrian,
            Class::Cyclist => Self::Cyclist,
        }
    }
}

/// One object's track at 10 Hz.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldTrack {
    /// Identifier, unique in the scene.
    pub id: i64,
    /// What it is.
    pub class: Class,
    /// Box length, metres.
    pub length: f32,
    /// Box width, metres.
    pub width: f32,
    /// State per time step, `None` when not observed.
    pub states: Vec<Option<State>>,
    /// Steps at which the object was there but hidden from the car (occluded):
    /// part of the truth, not of what the car knows. Shorter than `states`
    /// (or empty) means the rest is not hidden.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hidden: Vec<bool>,
}

impl WorldTrack {
    /// The state at step `t`, if known (the truth, seen by the car or not).
    pub fn at(&self, t: usize) -> Option<State> {
        self.states.get(t).copied().flatten()
    }

    /// The state at step `t` as the car saw it: `None` where unknown or hidden.
    pub fn observed(&self, t: usize) -> Option<State> {
        let hidden = self.hidden.get(t).copied().unwrap_or(false);
        self.at(t).filter(|_| !hidden)
    }
}

/// A lane: centre line in the direction of travel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldLane {
    /// Centre line points `[x, y]`.
    pub centre: Vec<[f32; 2]>,
    /// Full width, metres.
    pub width: f32,
    /// Lanes (indices) a vehicle can continue into.
    #[serde(default)]
    pub successors: Vec<usize>,
}

/// A whole scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldScene {
    /// Identifier, unique in a data set.
    pub id: String,
    /// Where it came from (command and seed, or source file).
    pub source: String,
    /// Lanes.
    pub lanes: Vec<WorldLane>,
    /// Crosswalk polygons.
    #[serde(default)]
    pub crosswalks: Vec<Vec<[f32; 2]>>,
    /// Drivable polygons beyond the lanes.
    #[serde(default)]
    pub drivable: Vec<Vec<[f32; 2]>>,
    /// All tracks, the ego's included.
    pub tracks: Vec<WorldTrack>,
    /// Index of the ego track.
    pub ego: usize,
    /// Where a recorded scene came from (dataset, scenario, which vehicle is
    /// the ego and why); `None` for simulated scenes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origin: Option<Origin>,
    /// A simulated scene's vehicle arrival rate (vehicles per entry lane
    /// per second, [`crate::data::sim::ArrivalRates::vehicle`]), which the
    /// oracle told the rate reads; `None` for recorded scenes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle_arrival_rate: Option<f32>,
}

/// The provenance of a recorded scene, carried into every sample's metadata.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Origin {
    /// The dataset (`womd`, `nuscenes`, `av2`, `ngsim`, `ind`, ...).
    pub dataset: String,
    /// The file format it was read from (`womd-json`, `scenarionet`, ...).
    pub format: String,
    /// The scenario's own id in its dataset.
    pub scenario: String,
    /// The ego's track id in the source.
    pub ego: String,
    /// How the ego was chosen: `recorded` (the recording vehicle) or
    /// `candidate K of N` (the documented rule where the source has none).
    pub ego_rule: String,
    /// The other road users' states between 2 Hz keyframes are
    /// interpolated (nuScenes): their futures are smoother than real ones.
    #[serde(default)]
    pub interpolated: bool,
    /// The source's time step, seconds, when it was resampled to 0.1 s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resampled_from_s: Option<f32>,
}

impl WorldScene {
    /// Number of time steps (the longest track).
    pub fn steps(&self) -> usize {
        self.tracks.iter().map(|t| t.states.len()).max().unwrap_or(0)
    }

    /// Checks what JSON cannot: indices in range, finite numbers, positive sizes.
    pub fn validate(&self) -> Result<()> {
        if self.ego >= self.tracks.len() {
            bail!("ego index {} but only {} tracks", self.ego, self.tracks.len());
        }
        for (i, lane) in self.lanes.iter().enumerate() {
            if lane.centre.len() < 2 {
                bail!("lane {i} has fewer than 2 points");
            }
            if !(lane.width > 0.0 && lane.width.is_finite()) {
                bail!("lane {i} has width {}", lane.width);
            }
            if lane.centre.iter().flatten().any(|v| !v.is_finite()) {
                bail!("lane {i} has a non-finite point");
            }
            if let Some(s) = lane.successors.iter().find(|&&s| s >= self.lanes.len()) {
                bail!("lane {i} has successor {s} past the {} lanes", self.lanes.len());
            }
        }
        for (kind, polys) in [("crosswalk", &self.crosswalks), ("drivable polygon", &self.drivable)] {
            for (i, p) in polys.iter().enumerate() {
                if p.len() < 3 || p.iter().flatten().any(|v| !v.is_finite()) {
                    bail!("{kind} {i} needs at least 3 finite points");
                }
            }
        }
        for (i, t) in self.tracks.iter().enumerate() {
            if !(t.length > 0.0 && t.width > 0.0 && t.length.is_finite() && t.width.is_finite()) {
                bail!("track {i} (id {}) has size {} x {}", t.id, t.length, t.width);
            }
            if t.states
                .iter()
                .flatten()
                .any(|s| !(s.x.is_finite() && s.y.is_finite() && s.heading.is_finite()))
            {
                bail!("track {i} (id {}) has a non-finite state", t.id);
            }
            if t.hidden.len() > t.states.len() {
                bail!(
                    "track {i} (id {}) has {} hidden flags for {} states",
                    t.id,
                    t.hidden.len(),
                    t.states.len()
                );
            }
        }
        Ok(())
    }
}

/// Longest line of a scene file: a 9 s scene with a hundred agents and its
/// map is well under 16 MB of JSON; a longer line is no scene, and is
/// refused before it is held whole.
pub const MAX_SCENE_LINE_BYTES: u64 = 64 << 20;

/// The scenes of a JSON-lines file, one at a time (memory: one line); a bad
/// line is an error naming the file, the line and why.
pub fn scenes(path: &Path) -> Result<impl Iterator<Item = Result<WorldScene>> + '_> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut reader = std::io::BufReader::new(file);
    let mut n = 0usize;
    let mut failed = false;
    Ok(std::iter::from_fn(move || {
        use std::io::Read;
        loop {
            if failed {
                return None;
            }
            n += 1;
            let mut line = Vec::new();
            let read = (&mut reader)
                .take(MAX_SCENE_LINE_BYTES + 1)
                .read_until(b'\n', &mut line)
                .with_context(|| format!("{}: cannot read line {n}", path.display()));
            let got = match read {
                Ok(got) => got,
                Err(e) => {
                    failed = true;
                    return Some(Err(e));
                }
            };
            if got == 0 {
                return None;
            }
            if line.len() as u64 > MAX_SCENE_LINE_BYTES {
                failed = true;
                return Some(Err(anyhow::anyhow!(
                    "{} line {n}: longer than any scene ({MAX_SCENE_LINE_BYTES} bytes at most)",
                    path.display()
                )));
            }
            if line.iter().all(u8::is_ascii_whitespace) {
                continue;
            }
            let scene = serde_json::from_slice::<WorldScene>(&line)
                .with_context(|| format!("{} line {n}: not a scene", path.display()))
                .and_then(|scene| {
                    scene
                        .validate()
                        .with_context(|| format!("{} line {n}", path.display()))?;
                    Ok(scene)
                });
            failed = scene.is_err();
            return Some(scene);
        }
    }))
}

/// Reads a JSON-lines scene file whole ([`scenes`], collected).
pub fn read_scenes(path: &Path) -> Result<Vec<WorldScene>> {
    scenes(path)?.collect()
}

/// Appends one scene as a JSON line.
pub fn write_scene(w: &mut impl Write, scene: &WorldScene) -> Result<()> {
    serde_json::to_writer(&mut *w, scene)?;
    w.write_all(b"\n")?;
    Ok(())
}

/// Writes scenes as JSON lines, atomically.
pub fn write_scenes(path: &Path, scenes: &[WorldScene]) -> Result<()> {
    crate::io::write_atomic(path, |w| scenes.iter().try_for_each(|s| write_scene(w, s)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.jsonl");
        let good = WorldScene {
            vehicle_arrival_rate: None,
            id: "a".into(),
            source: "test".into(),
            lanes: vec![WorldLane {
                centre: vec![[0.0, 0.0], [10.0, 0.0]],
                width: 3.5,
                successors: vec![],
            }],
            crosswalks: vec![],
            drivable: vec![],
            origin: None,
            tracks: vec![WorldTrack {
                id: 1,
                class: Class::Vehicle,
                length: 4.0,
                width: 2.0,
                states: vec![
                    Some(State {
                        x: 0.0,
                        y: 0.0,
                        heading: 0.0,
                    }),
                    None,
                ],
                hidden: vec![true],
            }],
            ego: 0,
        };
        write_scenes(&path, &[good.clone(), good.clone()]).unwrap();
        assert_eq!(read_scenes(&path).unwrap(), vec![good.clone(), good.clone()]);

        let mut text = std::fs::read_to_string(&path).unwrap();
        text.push_str("{\"id\": 3}\n");
        std::fs::write(&path, &text).unwrap();
        let err = format!("{:#}", read_scenes(&path).unwrap_err());
        assert!(err.contains("line 3"), "{err}");

        let mut bad = good.clone();
        bad.ego = 5;
        write_scenes(&path, &[bad]).unwrap();
        let err = format!("{:#}", read_scenes(&path).unwrap_err());
        assert!(err.contains("line 1") && err.contains("ego index 5"), "{err}");

        let mut bad = good;
        bad.tracks[0].hidden = vec![false; 3];
        write_scenes(&path, &[bad]).unwrap();
        let err = format!("{:#}", read_scenes(&path).unwrap_err());
        assert!(err.contains("3 hidden flags for 2 states"), "{err}");
    }

    #[test]
    fn a_hidden_state_is_the_truth_but_not_observed() {
        let s = State {
            x: 1.0,
            y: 2.0,
            heading: 0.0,
        };
        let t = WorldTrack {
            id: 0,
            class: Class::Vehicle,
            length: 4.0,
            width: 2.0,
            states: vec![Some(s), Some(s), Some(s)],
            hidden: vec![false, true],
        };
        assert_eq!([t.at(0), t.at(1), t.at(2)], [Some(s); 3]);
        assert_eq!([t.observed(0), t.observed(1), t.observed(2)], [Some(s), None, Some(s)]);
        assert_eq!(t.observed(3), None);
        // Written without the list when nothing is hidden, so older files read the same.
        let plain = WorldTrack { hidden: vec![], ..t };
        assert!(!serde_json::to_string(&plain).unwrap().contains("hidden"));
    }
}
