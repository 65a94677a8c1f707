//! `eomap import` on the recorded traffic of `../shared/data/real/`: every
//! file imports; per source the track and sample counts, a pose and a box
//! read by hand from the source file, an unseen vehicle, and the drawn
//! drivable area against the source's own polygons. Skips with a message
//! when the data is absent, unless `EOMAP_REQUIRE_DATA=1` (CI).

use eomap::geometry::{cell_centre, cell_of, Point, CELLS, GRID};
use eomap_tools::data::import::{self, Format, Options};
use eomap_tools::data::sample::{make_sample, EgoFrame};
use eomap_tools::data::world::{Class, WorldScene};
use std::path::PathBuf;

fn real(relative: &str) -> Option<PathBuf> {
    let tried = eomap_tools::shared_data_candidates(&format!("real/{relative}"));
    if let Some(path) = tried.iter().find(|p| p.exists()) {
        return Some(path.clone());
    }
    let list: Vec<String> = tried.iter().map(|p| p.display().to_string()).collect();
    if std::env::var("EOMAP_REQUIRE_DATA").is_ok_and(|v| v == "1") {
        panic!(
            "EOMAP_REQUIRE_DATA=1 but real/{relative} is in none of: {}",
            list.join(", ")
        );
    }
    eprintln!("SKIP: real/{relative} is in none of: {}", list.join(", "));
    None
}

/// Every scene of the inputs under `path`, with the format each was detected as.
fn scenes_of(path: &std::path::Path) -> (Vec<Format>, Vec<WorldScene>) {
    let inputs = import::inputs(&[path.to_path_buf()], None).unwrap();
    let formats = inputs.iter().map(|(_, f)| *f).collect();
    let scenes = inputs
        .iter()
        .flat_map(|(p, f)| import::scenes(p, *f, Options::default()).unwrap())
        .collect::<anyhow::Result<Vec<_>>>()
        .unwrap();
    (formats, scenes)
}

fn sample_count(scenes: &[WorldScene]) -> usize {
    scenes
        .iter()
        .map(|s| {
            import::present_steps(s, 1)
                .filter(|&t| make_sample(s, t).is_some())
                .count()
        })
        .sum()
}

fn track(scene: &WorldScene, id: i64) -> &eomap_tools::data::world::WorldTrack {
    scene.tracks.iter().find(|t| t.id == id).unwrap()
}

fn close(a: f32, b: f64, tol: f64) -> bool {
    (a as f64 - b).abs() <= tol
}

/// The recorded ego drives where it heads: over steps where it moves more
/// than 0.5 m in 0.5 s, the heading agrees with the direction of motion.
fn ego_heads_where_it_drives(scene: &WorldScene) {
    let ego = &scene.tracks[scene.ego];
    let (mut agree, mut n) = (0.0f32, 0);
    for t in 0..ego.states.len().saturating_sub(5) {
        if let (Some(a), Some(b)) = (ego.at(t), ego.at(t + 5)) {
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            if dx.hypot(dy) > 0.5 {
                agree += (dy.atan2(dx) - a.heading).cos();
                n += 1;
            }
        }
    }
    assert!(
        n == 0 || agree / n as f32 > 0.95,
        "{}: heading agrees {:.2}",
        scene.id,
        agree / n as f32
    );
}

/// Share of the region's cells where the drawn drivable channel agrees with
/// the source's drivable polygons and lane corridors (the polygons tested
/// cell by cell, unsimplified).
fn drivable_agreement(scene: &WorldScene, present: usize) -> f64 {
    let sample = make_sample(scene, present).unwrap();
    let frame = EgoFrame::new(scene.tracks[scene.ego].at(present).unwrap());
    let drawn = sample.input.plane(eomap::channel::DRIVABLE);
    let polys: Vec<Vec<Point>> = scene
        .drivable
        .iter()
        .map(|p| p.iter().map(|q| frame.point(q[0], q[1])).collect())
        .collect();
    let mut lanes = [false; CELLS];
    for lane in &scene.lanes {
        let centre: Vec<Point> = lane.centre.iter().map(|q| frame.point(q[0], q[1])).collect();
        eomap::coverage::lane_cells(&centre, lane.width, |i, _, _| lanes[i] = true);
    }
    let agree = (0..CELLS)
        .filter(|&i| {
            let c = cell_centre(i / GRID, i % GRID);
            let exact = lanes[i] || polys.iter().any(|p| eomap::coverage::contains(p, c));
            exact == (drawn[i] > 0)
        })
        .count();
    let share = agree as f64 / CELLS as f64;
    eprintln!(
        "{}@{present}: the drawn drivable area agrees with the source's on {:.2} % of cells",
        scene.id,
        100.0 * share
    );
    share
}

#[test]
fn womd_json_gpudrive_and_nocturne() {
    let Some(gpudrive) = real("womd_gpudrive_json") else {
        return;
    };
    let (formats, scenes) = scenes_of(&gpudrive);
    assert_eq!(formats, vec![Format::WomdJson; 62]);
    let recorded = scenes
        .iter()
        .filter(|s| s.origin.as_ref().unwrap().ego_rule == "recorded")
        .count();
    assert_eq!(
        (scenes.len(), recorded),
        (247, 10),
        "10 files name their SDC; the rest take up to 8 egos each"
    );
    assert_eq!(sample_count(&scenes), 9214);

    // tfrecord-00000-of-00150_2a173b334be3d32c: objects[14] is the SDC (id 2559),
    // at step 25 (10827.4926, 3059.1485), heading 1.58965 rad, 5.286 x 2.332 m.
    let s = scenes.iter().find(|s| s.id == "womd-2a173b334be3d32c").unwrap();
    let ego = &s.tracks[s.ego];
    let at = ego.at(25).unwrap();
    assert_eq!(ego.id, 2559);
    assert!(close(at.x, 10827.4926, 1e-3) && close(at.y, 3059.1485, 1e-3) && close(at.heading, 1.58965, 1e-4));
    assert!(close(ego.length, 5.286, 1e-4) && close(ego.width, 2.332, 1e-4));
    for s in scenes
        .iter()
        .filter(|s| s.origin.as_ref().unwrap().ego_rule == "recorded")
    {
        ego_heads_where_it_drives(s);
    }

    // Nocturne writes degrees: intersection_scenario objects[0] at step 10
    // heads -116.98516°, which is 2π - 2.04177 rad... wrapped: -2.04177.
    let Some(nocturne) = real("womd_nocturne_json/intersection_scenario.json.gz") else {
        return;
    };
    let (_, scenes) = scenes_of(&nocturne);
    let first = &scenes[0].tracks[0];
    let at = first.at(10).unwrap();
    assert!(close(at.x, -1644.0227, 1e-3) && close(at.y, -1650.7434, 1e-3));
    assert!(close(at.heading, (-116.98516f64).to_radians(), 1e-4), "{}", at.heading);
    // No SDC in the file: the ego rule, each ego with its own line of sight.
    let o = scenes[0].origin.as_ref().unwrap();
    assert!(o.ego_rule.starts_with("candidate 1 of "), "{}", o.ego_rule);
    assert!(scenes.iter().any(|s| s.tracks.iter().any(|t| t.hidden.contains(&true))));
}

#[test]
fn scenarionet_womd_nuscenes_and_the_legacy_variant() {
    let Some(dir) = real("scenarionet_pkl") else { return };
    let (formats, scenes) = scenes_of(&dir);
    assert_eq!(formats, vec![Format::Scenarionet; 10]);
    assert_eq!(scenes.len(), 10);
    assert_eq!(sample_count(&scenes), 1374);
    for s in &scenes {
        ego_heads_where_it_drives(s);
    }

    // sd_waymo_250011f460de6135: track 713 is the SDC; at step 30
    // (3672.4492, 1442.7335), heading -1.5780303, 5.286 x 2.332 m.
    let s = scenes.iter().find(|s| s.id == "womd-250011f460de6135").unwrap();
    let ego = &s.tracks[s.ego];
    let at = ego.at(30).unwrap();
    assert_eq!(ego.id, 713);
    assert!(close(at.x, 3672.4492, 1e-3) && close(at.y, 1442.7335, 1e-3) && close(at.heading, -1.5780303, 1e-5));
    assert!(close(ego.length, 5.286, 1e-3) && close(ego.width, 2.332, 1e-3));

    // nuScenes scene-0061: the ego at step 40 (400.78379, 1150.21939), heading
    // -1.8670083; its box is stored 1.73 long and 4.08 wide, read back as 4.08 x 1.73.
    let s = scenes.iter().find(|s| s.id == "nuscenes-scene-0061").unwrap();
    let ego = &s.tracks[s.ego];
    let at = ego.at(40).unwrap();
    assert!(close(at.x, 400.78379, 1e-3) && close(at.y, 1150.21939, 1e-3) && close(at.heading, -1.8670083, 1e-5));
    assert!(close(ego.length, 4.08, 1e-4) && close(ego.width, 1.73, 1e-4));
    let o = s.origin.as_ref().unwrap();
    assert!(
        o.interpolated && o.dataset == "nuscenes",
        "nuScenes is marked interpolated"
    );
    // Its lanes carry polygons: they are the drivable area.
    assert!(s.drivable.len() > 100, "{} polygons", s.drivable.len());
    let agree = drivable_agreement(s, 32);
    assert!(agree > 0.97, "drivable agreement {agree:.3}");

    // The legacy WOMD variant names the SDC at the top level (track 913).
    let s = scenes.iter().find(|s| s.id == "womd-1446dc44bd6fd420").unwrap();
    assert_eq!(s.tracks[s.ego].id, 913);
}

#[test]
fn argoverse2_sensor_logs_see_what_the_lidar_saw() {
    let Some(dir) = real("av2/sensor_logs") else { return };
    let (formats, scenes) = scenes_of(&dir);
    assert_eq!(formats, vec![Format::Av2Sensor; 2]);
    assert_eq!(sample_count(&scenes), 213);
    let s = scenes
        .iter()
        .find(|s| s.id == "av2-7fab2350-7eaf-3b7e-a39d-6937a4c1bede")
        .unwrap();
    assert_eq!(s.steps(), 156);
    // 103 road users of the kept categories and the AV; 1,797 of their
    // 10,570 boxes hold no lidar return: there, but hidden.
    assert_eq!(s.tracks.len(), 104);
    let boxes: usize = s.tracks.iter().map(|t| t.states.iter().flatten().count()).sum();
    let hidden: usize = s.tracks.iter().map(|t| t.hidden.iter().filter(|&&h| h).count()).sum();
    assert_eq!((boxes - 156, hidden), (10_570, 1_797));
    ego_heads_where_it_drives(s);

    // At sweep 30, the first REGULAR_VEHICLE row (a box 4.7015 x 1.7915 m, 298
    // returns) moved to the city frame with the ego pose by rotation matrices
    // (numpy, not this crate's quaternions): (5184.3605, 2420.0127), heading 2.545703.
    let at = s
        .tracks
        .iter()
        .filter(|t| close(t.length, 4.701546, 1e-4) && close(t.width, 1.791480, 1e-4))
        .find_map(|t| t.at(30).filter(|a| close(a.x, 5184.3605, 0.01)))
        .unwrap();
    assert!(
        close(at.y, 2420.0127, 0.01) && close(at.heading, 2.545703, 1e-4),
        "{at:?}"
    );
    let ego = s.tracks[s.ego].at(30).unwrap();
    assert!(close(ego.x, 5199.6102, 0.01) && close(ego.y, 2401.9077, 0.01) && close(ego.heading, -0.611440, 1e-4));

    // An unseen vehicle: track 1b37066c… is not seen in the region over sweeps
    // 40..=60 and enters it 1.8 s after sweep 60, at (14.06, 21.92) in the ego frame then.
    let sample = make_sample(s, 60).unwrap();
    let cell = cell_of(Point::new(14.06, 21.92)).unwrap().index();
    assert_eq!(sample.unseen[cell], 1);
    assert!(sample.eom[cell] <= 18, "{}", sample.eom[cell]);

    // The drivable area is the log's own polygons.
    let agree = drivable_agreement(s, 60);
    assert!(agree > 0.97, "drivable agreement {agree:.3}");
    // The second log names the ego's box: 4.877 x 2.0 m.
    let other = scenes.iter().find(|x| x.id != s.id).unwrap();
    assert!(close(other.tracks[other.ego].length, 4.877, 1e-4));
}

#[test]
fn argoverse2_forecasting() {
    let Some(dir) = real("av2/motion_forecasting") else {
        return;
    };
    let (formats, scenes) = scenes_of(&dir);
    assert_eq!(formats, vec![Format::Av2Forecasting]);
    let s = &scenes[0];
    assert_eq!((s.steps(), sample_count(&scenes)), (110, 60));
    // 58 tracks: static and background objects left out.
    assert!(s.tracks.len() < 58 && s.tracks.iter().all(|t| t.class != Class::Cyclist || t.length == 1.8));
    // The AV at timestep 50: (-432.53340, 1344.10156), heading 1.5013971.
    let at = s.tracks[s.ego].at(50).unwrap();
    assert!(close(at.x, -432.5334, 1e-3) && close(at.y, 1344.10156, 1e-3) && close(at.heading, 1.5013971, 1e-6));
    ego_heads_where_it_drives(s);
    // Its two drivable areas (153 and 105 vertices) are drawn as they are; the
    // scenario's map is cropped, so vehicles coming from beyond it arrive off it.
    let agree = drivable_agreement(s, 50);
    assert!(agree > 0.97, "drivable agreement {agree:.3}");
}

#[test]
fn commonroad_ngsim_and_ind() {
    let Some(dir) = real("commonroad_recorded") else { return };
    let (formats, scenes) = scenes_of(&dir);
    assert_eq!(formats, vec![Format::Commonroad; 5]);
    assert_eq!((scenes.len(), sample_count(&scenes)), (23, 679));
    // USA_US101-4_1_T-1: obstacle 373 (4.7244 x 2.1031 m) at time step 2 is at
    // (23.3306, -41.1123), orientation -0.76677.
    let s = scenes
        .iter()
        .find(|s| s.id.starts_with("ngsim-USA_US101-4_1_T-1"))
        .unwrap();
    let car = track(s, 373);
    let at = car.at(2).unwrap();
    assert!(close(at.x, 23.3306, 1e-4) && close(at.y, -41.1123, 1e-4) && close(at.heading, -0.76677, 1e-5));
    assert!(close(car.length, 4.7244, 1e-4) && close(car.width, 2.1031, 1e-4));
    // inD runs at 25 Hz: resampled to 10 Hz, and said so.
    let ind = scenes.iter().find(|s| s.id.starts_with("ind-")).unwrap();
    assert_eq!(ind.origin.as_ref().unwrap().resampled_from_s, Some(0.04));
    // Lanelets are the drivable area.
    let t = import::present_steps(ind, 1)
        .find(|&t| make_sample(ind, t).is_some())
        .unwrap();
    let agree = drivable_agreement(ind, t);
    assert!(agree > 0.97, "drivable agreement {agree:.3}");
}

#[test]
fn samples_name_their_origin_in_the_shard() {
    let Some(path) = real("av2/motion_forecasting") else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("set");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_eomap"))
        .args(["import", "--stride", "10", "--input"])
        .arg(&path)
        .arg("--out")
        .arg(&dir)
        .status()
        .unwrap();
    assert!(status.success());
    let shard = eomap_tools::data::shard::read_dir(&dir).unwrap();
    assert_eq!(shard.len(), 6, "present steps 20, 30, ..., 70 of 110");
    let o = shard.origin(1).unwrap();
    assert_eq!(
        (o.t0, o.origin.ego.as_str(), o.origin.dataset.as_str()),
        (30, "0", "av2")
    );
    assert_eq!(o.origin.scenario, "0a1e6f0a-1817-4a98-b02e-db8c9327d151");
    assert!(shard.ids[1].ends_with("@30"));
}

#[test]
fn a_split_imports_its_own_scenarios_only() {
    let Some(av2) = real("av2") else { return };
    let splits = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/real-splits.toml");
    let out = tempfile::tempdir().unwrap();
    let run = |role: &str, dir: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_eomap"))
            .args([
                "import", "--splits", splits, "--role", role, "--source", "av2", "--input",
            ])
            .arg(&av2)
            .arg("--out")
            .arg(out.path().join(dir))
            .output()
            .unwrap()
    };
    // Argoverse 2's report scenario is the forecasting one: its 60 windows, nothing else.
    let o = run("report", "report");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let shard = eomap_tools::data::shard::read_dir(&out.path().join("report")).unwrap();
    assert_eq!(shard.len(), 60);
    assert!(shard
        .origins
        .iter()
        .flatten()
        .all(|o| o.origin.format == "av2-forecasting"));
    // No Argoverse 2 scenario is a decision one: an error, and nothing written.
    let o = run("decision", "decision");
    assert_eq!(o.status.code(), Some(2));
    assert!(!out.path().join("decision").exists());
}
