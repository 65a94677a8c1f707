//! One inference and one rasterization on the host, with the spec's MAC count
//! so that criterion's time converts to MACs per second, then a per-layer
//! table: `cargo bench -p eomap --bench inference`.

use criterion::{criterion_group, Criterion, Throughput};
use eomap::channel;
use eomap::geometry::{Point, HISTORY_LEN};
use eomap::ops::{conv, floor};
use eomap::scene::{AgentClass, Lane, Pose, Track};
use eomap::{arch, blob::testing::random_blob, Eom, Model, Raster, Scene, Weights, Workspace};
use std::hint::black_box;

fn scene() -> Scene {
    let mut scene = Scene::new(4.6, 1.9);
    for k in 0..HISTORY_LEN {
        scene
            .ego
            .push(Some(Pose::new(-0.8 * (HISTORY_LEN - 1 - k) as f32, 0.0, 0.0)));
    }
    for lane in 0..4 {
        let y = -5.25 + 3.5 * lane as f32;
        scene
            .push_lane(Lane::new(&[Point::new(-10.0, y), Point::new(40.0, y)], 3.5).unwrap())
            .unwrap();
    }
    for i in 0..20 {
        let mut car = Track::new(AgentClass::Vehicle, 4.5, 1.9);
        for k in 0..HISTORY_LEN {
            car.push(Some(Pose::new(
                35.0 - 2.5 * i as f32 - 0.8 * k as f32,
                -5.25 + 3.5 * (i % 4) as f32,
                0.0,
            )));
        }
        scene.push_agent(car).unwrap();
    }
    scene
}

fn bench(c: &mut Criterion) {
    let blob = random_blob(1);
    let model = Model::new(Weights::parse(&blob).unwrap());
    let scene = scene();
    let mut raster = Raster::new();
    raster.draw(&scene).unwrap();
    let mut ws = Box::new(Workspace::new());
    let mut eom = Eom::free();

    let mut group = c.benchmark_group("kernel");
    group.throughput(Throughput::Elements(arch::MACS as u64));
    group.bench_function("predict (elements = MACs)", |b| {
        b.iter(|| model.predict(black_box(&raster), &mut ws, &mut eom).unwrap())
    });
    group.throughput(Throughput::Elements(1));
    group.bench_function("rasterize 20 agents, 4 lanes", |b| {
        b.iter(|| raster.draw(black_box(&scene)).unwrap())
    });
    group.finish();

    // The fast convolution against its reference on the largest layer (dec1a, 24->8 at 64x64),
    // so the speed-up is a ratio measured in one run.
    let layer = &arch::LAYERS[22];
    let weights = Weights::parse(&blob).unwrap();
    let r = weights.layer(22).unwrap();
    // Its input as one written-out tensor (no upsampling read through), 12-bit values.
    let p = eomap::ops::conv::Conv {
        upsampled: [false; 2],
        ..eomap::model::params::conv(layer, r, weights.activations())
    };
    let input: Vec<i16> = (0..layer.in_channels * 4096)
        .map(|i| (i * 37 % 4093) as i16 - 2046)
        .collect();
    let mut out = vec![0i16; layer.out_channels * 4096];
    let mut group = c.benchmark_group("conv dec1a (elements = MACs)");
    group.throughput(Throughput::Elements(layer.macs() as u64));
    group.bench_function("fast", |b| {
        b.iter(|| conv::conv2d(&p, &[black_box(&input)], &mut out).unwrap())
    });
    group.bench_function("reference", |b| {
        b.iter(|| conv::conv2d_reference(&p, &[black_box(&input)], &mut out).unwrap())
    });
    group.finish();

    // The physics floors after the head, on the scene's raster: plain, dilated by one and
    // two cells, and the dilated floor's reference, in one run.
    let (prior, drivable) = (raster.plane(channel::PRIOR), raster.plane(channel::DRIVABLE));
    let mut cells = eom.cells().to_vec();
    let mut group = c.benchmark_group("floor (one map)");
    group.bench_function("plain", |b| {
        b.iter(|| floor::floor_by_prior(&mut cells, black_box(prior), 2))
    });
    for dilation in 1..=floor::MAX_DILATION {
        group.bench_function(format!("dilated {dilation}"), |b| {
            b.iter(|| floor::floor_by_dilated_prior(&mut cells, black_box(prior), drivable, 2, dilation))
        });
    }
    group.bench_function("dilated 1, reference", |b| {
        b.iter(|| floor::floor_by_dilated_prior_reference(&mut cells, black_box(prior), drivable, 2, 1))
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench
}
/// Median time of every layer of the shipped model (the bundled blob) over 50 inferences (between the ends of
/// consecutive layers, through `predict_observed`), with its MACs per second:
/// where a change to an op shows.
fn layer_table() {
    let model = Model::new(Weights::parse(eomap::BUNDLED_BLOB).unwrap());
    let mut raster = Raster::new();
    raster.draw(&scene()).unwrap();
    let mut ws = Box::new(Workspace::new());
    let mut eom = Eom::free();
    let mut times = vec![Vec::new(); arch::LAYER_COUNT];
    for _ in 0..50 {
        let mut last = std::time::Instant::now();
        model
            .predict_observed(&raster, &mut ws, &mut eom, |layer, _| {
                let now = std::time::Instant::now();
                times[layer].push(now - last);
                last = now;
            })
            .unwrap();
    }
    println!(
        "{:>3} {:<8} {:>10} {:>10} {:>8}",
        "#", "layer", "median µs", "MACs", "GMAC/s"
    );
    let mut total = 0.0;
    for (i, (layer, t)) in arch::LAYERS.iter().zip(&mut times).enumerate() {
        t.sort();
        let us = t[t.len() / 2].as_secs_f64() * 1e6;
        total += us;
        let rate = if layer.macs() > 0 {
            format!("{:.1}", layer.macs() as f64 / us / 1e3)
        } else {
            "-".into()
        };
        println!("{i:>3} {:<8} {us:>10.1} {:>10} {rate:>8}", layer.name, layer.macs());
    }
    println!(
        "    {:<8} {total:>10.1} {:>10} {:>8.1}",
        "all",
        arch::MACS,
        arch::MACS as f64 / total / 1e3
    );
}

fn main() {
    benches();
    layer_table();
    Criterion::default().configure_from_args().final_summary();
}
