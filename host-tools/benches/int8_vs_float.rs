//! The shipped network on one simulated raster: the int8 kernel (bundled
//! blob) against the candle float model (shipped weights), and the kernel
//! with the previous map-head blob (`weights/map-head/`), in one run so the
//! ratios are measured, not assumed. One thread, as a planner's core would run it:
//! `cargo bench -p eomap-tools --bench int8_vs_float`.

use candle_core::Device;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use eomap::{Eom, Model, Raster, Weights, Workspace};
use eomap_tools::data::sample::ego_scene;
use eomap_tools::data::sim::{sample_times, simulate_scene};
use eomap_tools::float::model::{input_tensor, FloatModel};
use std::hint::black_box;
use std::path::Path;

fn raster() -> Raster {
    let world = simulate_scene(2027, 0);
    let t = sample_times(&world)[0];
    let (scene, _) = ego_scene(&world, t).expect("a sample time has an ego scene");
    let mut raster = Raster::new();
    raster.draw(&scene).expect("a simulated scene rasterizes");
    raster
}

fn bench(c: &mut Criterion) {
    // As the `eomap` command does: without it candle's forward pays page faults.
    eomap_tools::keep_freed_memory();
    let raster = raster();
    let model = Model::new(Weights::parse(eomap::BUNDLED_BLOB).expect("the bundled blob parses"));
    let mut ws = Box::new(Workspace::new());
    let mut eom = Eom::free();
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/eomap-f32.safetensors");
    let float = FloatModel::load(&weights, &Device::Cpu).expect("the shipped float weights load");
    let input = input_tensor(&[raster.as_slice()], &Device::Cpu).expect("input tensor");

    let map_head = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/map-head/eomap-int8.bin"))
        .expect("weights/map-head/eomap-int8.bin");
    let map_head = Model::new(Weights::parse(&map_head).expect("the map-head blob parses"));

    let mut group = c.benchmark_group("one map (elements = MACs)");
    group.throughput(Throughput::Elements(
        eomap::arch::macs_with(model.weights().head()) as u64
    ));
    group.bench_function("int8 kernel", |b| {
        b.iter(|| model.predict(black_box(&raster), &mut ws, &mut eom).unwrap())
    });
    group.bench_function("int8 kernel, map head", |b| {
        b.iter(|| map_head.predict(black_box(&raster), &mut ws, &mut eom).unwrap())
    });
    // candle's matrix products run on the rayon pool: from inside one of its
    // threads (as in `eomap eval`) they stay on it, from outside every
    // product pays a hand-over to a worker (measured: 8.2 ms against 3.5 ms).
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    group.bench_function("candle float", |b| {
        pool.install(|| b.iter(|| float.forward(black_box(&input), false).unwrap()))
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench
}
criterion_main!(benches);
