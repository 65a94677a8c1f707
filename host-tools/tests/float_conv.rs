//! The float model's convolution against a naive loop, on every convolution
//! shape of the spec (candle's own conv2d fails some of them).

use candle_core::{Device, Tensor};
use eomap::arch::{LayerKind, LAYERS};
use eomap_tools::float::model::conv2d_same;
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

/// The columns built from candle's own ops (pad, narrow, stack): slow, but
/// differentiated by candle's autograd, so it is the reference for the
/// custom op's backward pass.
fn im2col_by_candle_ops(x: &Tensor, k: usize, d: usize) -> Tensor {
    let (b, c, h, w) = x.dims4().unwrap();
    let pad = d * (k / 2);
    let padded = x
        .pad_with_zeros(2, pad, pad)
        .unwrap()
        .pad_with_zeros(3, pad, pad)
        .unwrap();
    let mut taps = Vec::new();
    for ky in 0..k {
        for kx in 0..k {
            taps.push(padded.narrow(2, ky * d, h).unwrap().narrow(3, kx * d, w).unwrap());
        }
    }
    Tensor::stack(&taps, 2).unwrap().reshape((b, c * k * k, h * w)).unwrap()
}

#[test]
fn im2col_gradient_equals_candle_autograd() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for (c, n, k, d) in [(3, 9, 3, 1), (2, 16, 3, 2), (4, 8, 3, 8), (5, 7, 1, 1)] {
        let x: Vec<f32> = (0..2 * c * n * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let g: Vec<f32> = (0..2 * c * k * k * n * n)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let x = candle_core::Var::from_vec(x, (2, c, n, n), &Device::Cpu).unwrap();
        let g = Tensor::from_vec(g, (2, c * k * k, n * n), &Device::Cpu).unwrap();
        let ours = x
            .apply_op1(eomap_tools::float::model::Im2Col { kernel: k, dilation: d })
            .unwrap();
        let reference = im2col_by_candle_ops(x.as_tensor(), k, d);
        let forward_error = max_abs_difference(&ours, &reference);
        assert_eq!(forward_error, 0.0, "forward c={c} n={n} k={k} d={d}");
        let grad_of = |cols: &Tensor| {
            let grads = (cols * &g).unwrap().sum_all().unwrap().backward().unwrap();
            grads.get(x.as_tensor()).unwrap().clone()
        };
        let backward_error = max_abs_difference(&grad_of(&ours), &grad_of(&reference));
        assert!(
            backward_error < 1e-5,
            "backward c={c} n={n} k={k} d={d}: {backward_error}"
        );
    }
}

/// `max |a − b|` over all elements.
fn max_abs_difference(a: &Tensor, b: &Tensor) -> f32 {
    (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar().unwrap()
}
