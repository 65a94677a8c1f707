//! The C API from C: `tests/c/api_test.c` is compiled with the host's C
//! compiler against the staticlib and `include/eomap.h`, builds a scene from
//! plain structs, predicts, queries the planner and feeds every kind of bad
//! input; its digests and verdict must equal the kernel's on the same scene
//! built in Rust.

use eomap::geometry::{Point, HISTORY_LEN};
use eomap::scene::{AgentClass, Lane, Polygon, Pose, Track};
use eomap::{Eom, Model, Raster, Scene, Verdict, Weights, Workspace};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The staticlib, built now in this test's own profile (`cargo test` builds
/// only the rlib a test links, so the `.a` beside it may be stale).
fn staticlib() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let profile_dir = exe.parent().and_then(Path::parent).unwrap();
    let profile = profile_dir.file_name().unwrap().to_str().unwrap();
    let profile = if profile == "debug" { "dev" } else { profile };
    let built = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .args(["build", "--quiet", "--profile", profile, "-p", "eomap-ffi", "--lib"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(built.status.success(), "{}", String::from_utf8_lossy(&built.stderr));
    profile_dir.join("libeomap_ffi.a")
}

/// The same track as `straight` in api_test.c, in the same f32 operations.
fn straight(class: AgentClass, x: f32, y: f32, speed: f32, heading: f32) -> Track {
    let (length, width) = if class == AgentClass::Vehicle {
        (4.5, 1.9)
    } else {
        (0.8, 0.8)
    };
    let mut t = Track::new(class, length, width);
    for k in 0..HISTORY_LEN {
        let ago = 0.1f32 * (HISTORY_LEN - 1 - k) as f32;
        t.push(Some(Pose::new(
            x - speed * ago * heading.cos(),
            y - speed * ago * heading.sin(),
            heading,
        )));
    }
    t
}

fn expected_line() -> String {
    let mut scene = Scene::new(4.6, 1.9);
    scene.ego = straight(AgentClass::Vehicle, 0.0, 0.0, 8.0, 0.0);
    let lane = |a: (f32, f32), b: (f32, f32)| Lane::new(&[Point::new(a.0, a.1), Point::new(b.0, b.1)], 3.5).unwrap();
    scene.push_lane(lane((-10.0, -1.75), (40.0, -1.75))).unwrap();
    scene.push_lane(lane((40.0, 1.75), (-10.0, 1.75))).unwrap();
    scene
        .push_agent(straight(AgentClass::Vehicle, 30.0, 1.75, 12.0, std::f32::consts::PI))
        .unwrap();
    let corners = [(12.0, -4.0), (15.0, -4.0), (15.0, 4.0), (12.0, 4.0)].map(|(x, y)| Point::new(x, y));
    scene.push_crosswalk(Polygon::new(&corners).unwrap()).unwrap();
    let mut raster = Raster::new();
    raster.draw(&scene).unwrap();
    let model = Model::new(Weights::parse(eomap::BUNDLED_BLOB).unwrap());
    let mut eom = Eom::free();
    model
        .predict(&raster, &mut Box::new(Workspace::new()), &mut eom)
        .unwrap();
    let path: Vec<Pose> = (0..30).map(|k| Pose::new(k as f32, 0.0, 0.0)).collect();
    let v = match eom.first_conflict(&path, 4.6, 1.9, 2).unwrap() {
        Verdict::Clear => "0 0 0 0 0".to_string(),
        Verdict::Conflict { step, cell, earliest } => {
            format!("1 {step} {} {} {}", cell.row, cell.col, earliest.to_bits())
        }
    };
    format!("raster {:08x} eom {:08x} verdict {v}", raster.digest(), eom.digest())
}

#[test]
fn the_c_api_from_c_agrees_with_the_kernel_and_refuses_bad_input() {
    let lib = staticlib();
    assert!(lib.exists(), "{} was not built", lib.display());
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = tempfile_dir();
    let exe = dir.join("api_test");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let built = Command::new(&cc)
        .args(["-O2", "-std=c11", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(root.join("include"))
        .arg(root.join("ffi/tests/c/api_test.c"))
        .arg(&lib)
        .args(["-lm", "-lpthread", "-ldl", "-o"])
        .arg(&exe)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cc}: {e}"));
    assert!(built.status.success(), "{}", String::from_utf8_lossy(&built.stderr));
    let run = Command::new(&exe)
        .arg(root.join("weights/eomap-int8.bin"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{text}{}", String::from_utf8_lossy(&run.stderr));
    assert!(text.lines().any(|l| l.ends_with(" passed, 0 failed")), "{text}");
    let passed: usize = text
        .lines()
        .find_map(|l| l.strip_suffix(" passed, 0 failed"))
        .and_then(|n| n.parse().ok())
        .unwrap();
    assert!(passed >= 30, "{text}");
    let line = text.lines().find(|l| l.starts_with("raster ")).unwrap();
    assert_eq!(line, expected_line(), "{text}");
    // The other kind of head: the same calls, the trade-off branch the bundled blob does not take.
    let bundled = Weights::parse(eomap::BUNDLED_BLOB).unwrap().head();
    let other = match bundled {
        eomap::arch::HeadKind::Map => eomap::arch::HeadKind::Distribution,
        eomap::arch::HeadKind::Distribution => eomap::arch::HeadKind::Map,
    };
    let other_blob = dir.join("other.bin");
    let bits = eomap::ops::ActivationBits::INT12;
    std::fs::write(&other_blob, eomap::blob::testing::random_blob_with_head(3, bits, other)).unwrap();
    let run = Command::new(&exe).arg(&other_blob).output().unwrap();
    let text = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{other:?} head: {text}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(text.lines().any(|l| l.ends_with(" passed, 0 failed")), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn tempfile_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("eomap-ffi-c-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
