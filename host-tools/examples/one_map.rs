//! One map, one thread, timed in-process: the int8 kernel (bundled blob)
//! and candle's float model (shipped weights) on the simulated raster of
//! `benches/int8_vs_float.rs`, each the median of `RUNS` runs after a
//! warm-up, printed as one JSON line. `scripts/host_speed.py` runs it
//! between rounds of onnxruntime so that every ratio it reports is read
//! within seconds on one machine state:
//! `cargo run --release -p eomap-tools --example one_map -- RUNS`.

use candle_core::Device;
use eomap::{Eom, Model, Raster, Weights, Workspace};
use eomap_tools::data::sample::ego_scene;
use eomap_tools::data::sim::{sample_times, simulate_scene};
use eomap_tools::float::model::{input_tensor, FloatModel};
use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

/// The median time of `runs` calls of `f` after `runs / 10 + 3` untimed ones, in ms.
fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..runs / 10 + 3 {
        f();
    }
    let mut times: Vec<f64> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let runs: usize = std::env::args().nth(1).map_or(Ok(200), |a| a.parse())?.max(1);
    eomap_tools::keep_freed_memory();
    let world = simulate_scene(2027, 0);
    let t = sample_times(&world)[0];
    let (scene, _) = ego_scene(&world, t).ok_or("a sample time has an ego scene")?;
    let mut raster = Raster::new();
    raster.draw(&scene)?;
    let model = Model::new(Weights::parse(eomap::BUNDLED_BLOB)?);
    let mut ws = Box::new(Workspace::new());
    let mut eom = Eom::free();
    let int8 = median_ms(runs, || {
        model
            .predict(black_box(&raster), &mut ws, &mut eom)
            .expect("the bundled blob predicts");
    });
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/eomap-f32.safetensors");
    let float = FloatModel::load(&weights, &Device::Cpu)?;
    let input = input_tensor(&[raster.as_slice()], &Device::Cpu)?;
    // As the bench: candle's products stay on the one thread of this pool.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let candle = pool.install(|| {
        median_ms(runs / 4, || {
            float.forward(black_box(&input), false).expect("the float model runs");
        })
    });
    println!(
        "{}",
        serde_json::json!({ "int8_ms": int8, "candle_ms": candle, "runs": runs })
    );
    Ok(())
}
