//! The float model's convolution against a naive loop, on every convolution
//! shape of the spec (candle's own conv2d fails some of them).

use candle_core::{Device, Tensor};
use eomap::arch::{LayerKind, LAYERS};
use eomap_tools::model::conv2d_same;
use rand::{Rng, SeedableRng};

#[test]
fn conv2d_same_is_exact_on_every_spec_shape() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    for l in LAYERS
        .iter()
        .filter(|l| matches!(l.kind, LayerKind::Conv | LayerKind::Head))
    {
        let (cin, cout, n, k, d) = (l.in_channels, l.out_channels, l.size, l.kernel, l.dilation);
        let x: Vec<f32> = (0..2 * cin * n * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let w: Vec<f32> = (0..cout * cin * k * k).map(|_| rng.random_range(-1.0..1.0)).collect();
        let xt = Tensor::from_vec(x.clone(), (2, cin, n, n), &Device::Cpu).unwrap();
        let wt = Tensor::from_vec(w.clone(), (cout, cin, k, k), &Device::Cpu).unwrap();
        let y: Vec<f32> = conv2d_same(&xt, &wt, d)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let p = (d * (k / 2)) as isize;
        let mut worst = 0f32;
        for b in 0..2 {
            for co in 0..cout {
                for yy in 0..n {
                    for xx in 0..n {
                        let mut acc = 0f32;
                        for ci in 0..cin {
                            for ky in 0..k {
                                for kx in 0..k {
                                    let iy = yy as isize + (ky * d) as isize - p;
                                    let ix = xx as isize + (kx * d) as isize - p;
                                    if iy < 0 || ix < 0 || iy >= n as isize || ix >= n as isize {
                                        continue;
                                    }
                                    acc += w[((co * cin + ci) * k + ky) * k + kx]
                                        * x[((b * cin + ci) * n + iy as usize) * n + ix as usize];
                                }
                            }
                        }
                        worst = worst.max((acc - y[((b * cout + co) * n + yy) * n + xx]).abs());
                    }
                }
            }
        }
        assert!(worst < 1e-3, "{}: max error {worst}", l.name);
    }
}
