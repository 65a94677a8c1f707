//! The float model in candle, built from the kernel's architecture spec
//! ([`eomap::arch::LAYERS`]): one forward step per spec layer, the same ops
//! as the int8 graph, so the quantizer can calibrate every layer's output.
//!
//! ## Tensor names (for PyTorch users)
//! `weights/eomap-f32.safetensors` holds, for every convolution layer of
//! the spec (`enc1a`, `enc1b`, `enc2a`, `enc2b`, `enc3a`, `enc3b`, `dil1`,
//! `dil2`, `dil3`, `key`, `query`, `dec2a`, `dec2b`, `dec1a`, `dec1b`,
//! `head`), `NAME.weight` F32 `[out, in, k, k]` and `NAME.bias` F32 `[out]`,
//! as `torch.nn.Conv2d` stores them. The input is the raster divided by 127;
//! the output is `min(31 · sigmoid(head), T)` in steps, set to 0 on the cells the
//! input shows occupied now ([`free_mask`]). A model trained with
//! `--head cdf` has a 30-channel `head` instead ([`HeadKind::Cdf`]) and its
//! map is a decision at a trade-off recorded in the metadata ([`cdf_steps`]).

use super::weight_grid;
use anyhow::{bail, Context, Result};
use candle_core::{DType, Device, Tensor, Var};
use eomap::arch::{LayerKind, INPUT, LAYERS, NONE};
use eomap::geometry::{GRID, T};
use eomap::ops::head::HEAD_SCALE;
use std::collections::HashMap;
use std::path::Path;

pub use super::im2col::Im2Col;

/// The trainable float U-Net.
pub struct FloatModel {
    /// `(weight, bias)` per spec layer that has parameters.
    pub params: Vec<Option<(Var, Var)>>,
    /// Run the attention unit (off for the `attention` ablation: `F' = F`).
    pub attention: bool,
    /// Feed the physics prior channel (off for the `prior` ablation: the
    /// network sees it as 0; the known-occupied mask still uses it).
    pub prior: bool,
    /// Run every convolution with its weights rounded to their int8 grid
    /// (straight through, [`weight_grid::straight_through`]) and save them
    /// rounded: `eomap train --int8-weights`. Off for loaded weights, which
    /// are used as they are.
    pub int8_weights: bool,
    /// What the head predicts.
    pub head: HeadKind,
    /// The distributional head's prior offsets ([`PRIOR_OFFSETS_NAME`],
    /// `[T, CDF_BINS]`): a cell the physics prior reaches at step `k` adds
    /// row `k` to its bins' logits (`eomap train --prior-offsets`). The
    /// network's own layers cannot easily turn the prior channel's value into
    /// a step function at each bin's threshold; this table hands the head
    /// that step directly, so the network learns a correction to physics.
    /// The kernel runs it in [`eomap::ops::cdf_head`].
    pub prior_offsets: Option<Var>,
}

/// Safetensors name of [`FloatModel::prior_offsets`].
pub const PRIOR_OFFSETS_NAME: &str = "head.prior_offsets";

/// What the head predicts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HeadKind {
    /// The map itself: one logit per cell, `min(31 · sigmoid, T)` steps (the paper's head).
    Map,
    /// The distribution of the truth: [`CDF_BINS`] logits per cell, bin `j`
    /// the log-odds of `Pr(E <= j)`, trained by cross-entropy
    /// (`eomap train --head cdf`). The map is the decision at trade-off
    /// `lambda` ([`cdf_steps`]): moving `lambda` moves the map along the
    /// MR–aggressiveness curve, as the bias shift moves a [`HeadKind::Map`].
    /// The int8 kernel runs it as [`eomap::ops::cdf_head`].
    Cdf {
        /// Miss probability one step of aggressiveness is worth.
        lambda: f64,
    },
}

impl HeadKind {
    /// Logits per cell.
    pub fn bins(self) -> usize {
        self.spec().out_channels
    }

    /// The kernel's kind of head.
    pub fn kind(self) -> eomap::arch::HeadKind {
        match self {
            HeadKind::Map => eomap::arch::HeadKind::Map,
            HeadKind::Cdf { .. } => eomap::arch::HeadKind::Distribution,
        }
    }

    /// The spec's head layer for this head ([`eomap::arch::head_layer`]).
    pub fn spec(self) -> eomap::arch::Layer {
        eomap::arch::head_layer(self.kind())
    }
}

/// Bins of the distributional head: one per step of the horizon, `Pr(E <= j)` for j = 0..T-1
/// (`Pr(E <= T)` is 1). The kernel's constant, so the two cannot drift.
pub const CDF_BINS: usize = eomap::arch::CDF_BINS;
/// The distributional head's trade-off when none is recorded: about where
/// `ci` and the map head sit (aggressiveness 9-12 on the simulated sets).
pub const CDF_LAMBDA: f64 = 0.004;
/// Safetensors metadata key of the distributional head's trade-off.
pub const CDF_LAMBDA_KEY: &str = "cdf_lambda";

/// What a forward pass gives.
pub struct Forward {
    /// Predicted earliest occupancy in steps, `[B, 64, 64]`, in `[0, T]`:
    /// `min(31 · sigmoid(logit), T)`, 0 where the input shows the cell occupied.
    pub steps: Tensor,
    /// Every layer's output when asked (`None` otherwise): the head's entry is its logit.
    pub outputs: Vec<Option<Tensor>>,
    /// The head's output `[B, bins, 64, 64]`.
    pub logit: Tensor,
}

/// He-normal weights from our own seeded generator (candle's CPU RNG cannot be seeded).
fn kaiming(rng: &mut impl rand::Rng, out: usize, inp: usize, k: usize, dev: &Device) -> Result<Tensor> {
    let std = (2.0 / (inp * k * k) as f64).sqrt();
    let normal = rand_distr::Normal::new(0.0, std)?;
    let v: Vec<f32> = (0..out * inp * k * k).map(|_| rng.sample(normal) as f32).collect();
    Ok(Tensor::from_vec(v, (out, inp, k, k), dev)?)
}

impl FloatModel {
    /// The spec's layer `index` with this model's head ([`eomap::arch::layer_with_head`]).
    pub fn layer(&self, index: usize) -> eomap::arch::Layer {
        eomap::arch::layer_with_head(index, self.head.kind())
    }

    /// A freshly initialised model: He initialisation; the head's bias starts at
    /// -1 (P ≈ 8 steps, "early" and far from sigmoid saturation). Starting late
    /// lets the hard loss (γ_h = 1000) slam every cell to 0 in the first steps,
    /// where the sigmoid saturates and training stalls — measured: an all-zero
    /// map after 120 steps at lr 1e-3.
    pub fn new(dev: &Device, seed: u64, attention: bool) -> Result<Self> {
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
        let mut params = Vec::new();
        for l in LAYERS.iter() {
            params.push(match l.kind {
                LayerKind::Conv | LayerKind::Head => {
                    let w = kaiming(&mut rng, l.out_channels, l.in_channels, l.kernel, dev)?;
                    let w = if l.relu { w } else { (w * 0.5)? };
                    let b = if l.kind == LayerKind::Head {
                        Tensor::full(-1f32, l.out_channels, dev)?
                    } else {
                        Tensor::zeros(l.out_channels, DType::F32, dev)?
                    };
                    Some((Var::from_tensor(&w)?, Var::from_tensor(&b)?))
                }
                _ => None,
            });
        }
        Ok(Self {
            params,
            attention,
            prior: true,
            int8_weights: false,
            head: HeadKind::Map,
            prior_offsets: None,
        })
    }

    /// Adds zero prior offsets to a distributional head (a model that has
    /// them keeps its own): the map is unchanged until training moves them.
    pub fn with_prior_offsets(mut self) -> Result<Self> {
        if self.head == HeadKind::Map {
            bail!("prior offsets belong to the distributional head; this model has the map head");
        }
        if self.prior_offsets.is_none() {
            let dev = self.params[LAYERS.len() - 1]
                .as_ref()
                .context("head")?
                .0
                .device()
                .clone();
            self.prior_offsets = Some(Var::from_tensor(&Tensor::zeros((T, CDF_BINS), DType::F32, &dev)?)?);
        }
        Ok(self)
    }

    /// Replaces the head by a fresh distributional one ([`HeadKind::Cdf`]).
    pub fn with_cdf_head(mut self, seed: u64) -> Result<Self> {
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed ^ 0xCDF);
        let head = LAYERS.len() - 1;
        let l = &LAYERS[head];
        let dev = self.params[head].as_ref().context("head")?.0.device().clone();
        let w = (kaiming(&mut rng, CDF_BINS, l.in_channels, l.kernel, &dev)? * 0.5)?;
        // Start at "rarely occupied": Pr = sigmoid(-4) = 1.8 %.
        let b = Tensor::full(-4f32, CDF_BINS, &dev)?;
        self.params[head] = Some((Var::from_tensor(&w)?, Var::from_tensor(&b)?));
        self.head = HeadKind::Cdf { lambda: CDF_LAMBDA };
        Ok(self)
    }

    /// All trainable variables with their names, in spec order.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let mut out = Vec::new();
        for (l, p) in LAYERS.iter().zip(&self.params) {
            if let Some((w, b)) = p {
                out.push((format!("{}.weight", l.name), w.clone()));
                out.push((format!("{}.bias", l.name), b.clone()));
            }
        }
        if let Some(t) = &self.prior_offsets {
            out.push((PRIOR_OFFSETS_NAME.to_string(), t.clone()));
        }
        out
    }

    /// Saves the weights as safetensors (atomically), with `metadata`.
    pub fn save(&self, path: &Path, metadata: &HashMap<String, String>) -> Result<()> {
        crate::io::write_bytes(path, &self.to_bytes(metadata)?)
    }

    /// The weights as the bytes of a safetensors file (with
    /// [`Self::int8_weights`], the convolutions' weights on their int8 grid,
    /// as the forward pass used them).
    pub fn to_bytes(&self, metadata: &HashMap<String, String>) -> Result<Vec<u8>> {
        let mut tensors = Vec::new();
        for (name, v) in self.named_vars() {
            let t = v.as_tensor();
            let on_grid = self.int8_weights && t.rank() == 4;
            tensors.push((name, if on_grid { weight_grid::snapped(t)? } else { t.clone() }));
        }
        tensors_to_bytes(&tensors, metadata)
    }

    /// Loads weights, checking every tensor's presence and shape against the spec. Weights
    /// trained with `--ablate attention` or `--ablate prior` (as their metadata says) load
    /// as they were trained: without the attention unit, or with the prior channel zeroed.
    pub fn load(path: &Path, dev: &Device) -> Result<Self> {
        let (tensors, metadata) = read_safetensors(path, dev)?;
        let ablated = metadata.get("ablate").cloned().unwrap_or_default();
        let head = if tensors.get("head.bias").is_some_and(|t| t.dims() == [CDF_BINS]) {
            let lambda = match metadata.get(CDF_LAMBDA_KEY) {
                None => CDF_LAMBDA,
                Some(v) => v
                    .parse::<f64>()
                    .ok()
                    .filter(|l| l.is_finite() && *l > 0.0)
                    .with_context(|| {
                        format!(
                            "{}: metadata {CDF_LAMBDA_KEY} = {v:?} is no positive number",
                            path.display()
                        )
                    })?,
            };
            HeadKind::Cdf { lambda }
        } else {
            HeadKind::Map
        };
        let mut params = Vec::new();
        for l in LAYERS.iter() {
            params.push(match l.kind {
                LayerKind::Conv | LayerKind::Head => {
                    let get = |suffix: &str, shape: &[usize]| -> Result<Var> {
                        let name = format!("{}.{suffix}", l.name);
                        let t = tensors
                            .get(&name)
                            .with_context(|| format!("{}: tensor `{name}` is missing", path.display()))?;
                        if t.dims() != shape {
                            bail!(
                                "{}: tensor `{name}` has shape {:?}, the spec says {:?}",
                                path.display(),
                                t.dims(),
                                shape
                            );
                        }
                        // `read_safetensors` refused every dtype but F32: nothing is converted.
                        Ok(Var::from_tensor(t)?)
                    };
                    let out = if l.kind == LayerKind::Head {
                        head.bins()
                    } else {
                        l.out_channels
                    };
                    let w = get("weight", &[out, l.in_channels, l.kernel, l.kernel])?;
                    let b = get("bias", &[out])?;
                    Some((w, b))
                }
                _ => None,
            });
        }
        let prior_offsets = match tensors.get(PRIOR_OFFSETS_NAME) {
            None => None,
            Some(_) if head == HeadKind::Map => bail!(
                "{}: tensor `{PRIOR_OFFSETS_NAME}` belongs to the distributional head, and this model has the map head",
                path.display()
            ),
            Some(_) if ablated == "prior" => bail!(
                "{}: tensor `{PRIOR_OFFSETS_NAME}` reads the prior channel, which `--ablate prior` leaves out",
                path.display()
            ),
            Some(t) if t.dims() != [T, CDF_BINS] => bail!(
                "{}: tensor `{PRIOR_OFFSETS_NAME}` has shape {:?}, it must be [{T}, {CDF_BINS}]",
                path.display(),
                t.dims()
            ),
            Some(t) => Some(Var::from_tensor(t)?),
        };
        Ok(Self {
            params,
            attention: ablated != "attention",
            prior: ablated != "prior",
            int8_weights: false,
            head,
            prior_offsets,
        })
    }

    /// Runs the network on `input` (`[B, 8, 64, 64]`, raster / 127).
    pub fn forward(&self, input: &Tensor, keep_outputs: bool) -> Result<Forward> {
        self.forward_edited(input, keep_outputs, |_, out| Ok(out))
    }

    /// [`Self::forward`] with every layer's output passed through `edit(layer, output)`
    /// before any later layer reads it (the quantizer rounds one layer's output
    /// to its int8 grid this way, to see what that alone does to the map).
    pub fn forward_edited(
        &self,
        input: &Tensor,
        keep_outputs: bool,
        edit: impl Fn(usize, Tensor) -> Result<Tensor>,
    ) -> Result<Forward> {
        let mask = free_mask(input)?;
        let offsets = match &self.prior_offsets {
            Some(table) => Some(prior_offsets(input, table.as_tensor())?),
            None => None,
        };
        let input = &if self.prior {
            input.clone()
        } else {
            let prior = eomap::channel::PRIOR;
            const { assert!(eomap::channel::PRIOR + 1 == eomap::channel::COUNT) };
            let zeros = input.narrow(1, prior, 1)?.zeros_like()?;
            Tensor::cat(&[&input.narrow(1, 0, prior)?, &zeros], 1)?
        };
        let mut outputs: Vec<Option<Tensor>> = Vec::with_capacity(LAYERS.len());
        let mut steps = None;
        let mut logit = None;
        for (i, l) in LAYERS.iter().enumerate() {
            let get = |slot: u8| -> Result<Tensor> {
                match slot {
                    INPUT => Ok(input.clone()),
                    NONE => bail!("layer {} reads no input", l.name),
                    j => outputs[j as usize].clone().context("layer output dropped"),
                }
            };
            let a = get(l.inputs[0])?;
            let out = match l.kind {
                LayerKind::Conv | LayerKind::Head => {
                    let x = if l.inputs[1] == NONE {
                        a
                    } else {
                        Tensor::cat(&[&a, &get(l.inputs[1])?], 1)?
                    };
                    let (w, b) = self.params[i].as_ref().context("conv without parameters")?;
                    let w = if self.int8_weights {
                        weight_grid::straight_through(w.as_tensor())?
                    } else {
                        w.as_tensor().clone()
                    };
                    let y = conv2d_same(&x, &w, l.dilation.max(1))?;
                    let y = y.broadcast_add(&b.as_tensor().reshape((1, b.dim(0)?, 1, 1))?)?;
                    if l.relu {
                        y.relu()?
                    } else {
                        y
                    }
                }
                LayerKind::MaxPool => a.max_pool2d(2)?,
                LayerKind::Upsample => {
                    let (_, _, h, w) = a.dims4()?;
                    a.upsample_nearest2d(2 * h, 2 * w)?
                }
                LayerKind::Add => (a + get(l.inputs[1])?)?,
                LayerKind::Softmax => {
                    let q = get(l.inputs[1])?;
                    let (b, _, h, w) = a.dims4()?;
                    let logits = (a * q)?.sum_keepdim(1)?.reshape((b, h * w))?;
                    candle_nn::ops::softmax_last_dim(&logits)?.reshape((b, 1, h, w))?
                }
                LayerKind::Gate => {
                    if self.attention {
                        let weights = get(l.inputs[1])?;
                        (&a + a.broadcast_mul(&weights)?)?
                    } else {
                        a
                    }
                }
            };
            let out = match (&offsets, l.kind) {
                (Some(o), LayerKind::Head) => (out + o)?,
                _ => out,
            };
            let out = edit(i, out)?;
            if l.kind == LayerKind::Head {
                steps = Some(match self.head {
                    HeadKind::Map => head_steps(&out, &mask)?,
                    HeadKind::Cdf { lambda } => cdf_steps(&cdf_of(&out)?, &mask, lambda)?,
                });
                logit = Some(out.clone());
            }
            outputs.push(Some(out));
            // Free what no later layer reads, unless asked to keep everything.
            if !keep_outputs {
                for (j, o) in outputs.iter_mut().enumerate().take(i + 1) {
                    if eomap::arch::last_use(j) <= i {
                        *o = None;
                    }
                }
            }
        }
        Ok(Forward {
            steps: steps.context("no head")?,
            outputs,
            logit: logit.context("no head")?,
        })
    }
}

/// The prior offsets of every cell, `[B, CDF_BINS, 64, 64]`: row `k` of
/// `table` (`[T, CDF_BINS]`) where the raster's prior channel (`input`,
/// `[B, C, 64, 64]`, raster / 127) holds [`eomap::channel::prior_value`]`(k)`,
/// 0 elsewhere: the cells and rows [`eomap::channel::prior_step`] gives the kernel.
pub fn prior_offsets(input: &Tensor, table: &Tensor) -> Result<Tensor> {
    let (b, _, h, w) = input.dims4()?;
    let v = (input.narrow(1, eomap::channel::PRIOR, 1)? * 127.0)?.round()?;
    let values: Vec<f32> = (0..T).map(|k| eomap::channel::prior_value(k) as f32).collect();
    let values = Tensor::from_vec(values, (1, T, 1, 1), input.device())?;
    // One-hot over the prior's step, `[B, T, H·W]`; no row where the prior is 0.
    let onehot = v.broadcast_eq(&values)?.to_dtype(DType::F32)?.reshape((b, T, h * w))?;
    let rows = table.t()?.contiguous()?; // [bins, T]
    Ok(rows.broadcast_matmul(&onehot)?.reshape((b, CDF_BINS, h, w))?)
}

/// The head's map in steps from its logit `[B, 1, 64, 64]`: `min(31 · sigmoid, T)`,
/// 0 where `mask` (from [`free_mask`]) is 0. The one definition of the head's
/// output, for the forward pass and for maps at a shifted logit.
pub fn head_steps(logit: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let p = (candle_nn::ops::sigmoid(logit)? * HEAD_SCALE as f64)?.minimum(T as f64)?;
    Ok((p.reshape((p.dim(0)?, GRID, GRID))? * mask)?)
}

/// The distributional head's `c_k = Pr(E < k)` for k = 0..=T, `[B, T + 1, 64, 64]`,
/// from its logits `[B, T, 64, 64]`: `c_0 = 0`, `c_k` the running maximum of
/// `sigmoid` over bins `0..k` (a distribution function never falls, the bins
/// are trained one by one).
pub fn cdf_of(logit: &Tensor) -> Result<Tensor> {
    let q = candle_nn::ops::sigmoid(logit)?;
    let mut c = vec![q.narrow(1, 0, 1)?.zeros_like()?];
    for j in 0..q.dim(1)? {
        let next = q.narrow(1, j, 1)?.maximum(&c[j])?;
        c.push(next);
    }
    Ok(Tensor::cat(&c, 1)?)
}

/// The map at trade-off `lambda` from [`cdf_of`]'s `c` `[B, T + 1, 64, 64]`:
/// per cell the step `k` in 0..=T that minimises `c_k + lambda · (31 - k)`,
/// the cell's expected miss (`P = k` is late exactly when `E < k`) plus
/// `lambda` times its aggressiveness; 0 where `mask` is 0. Summed over the
/// cells this is MR + lambda · aggressiveness (up to the scales of the two
/// means), so each `lambda` is the best map for its point of the curve when
/// the probabilities are right. Ties go to the earliest step.
pub fn cdf_steps(c: &Tensor, mask: &Tensor, lambda: f64) -> Result<Tensor> {
    let (b, options, h, w) = c.dims4()?;
    let ks: Vec<f32> = (0..options).map(|k| (lambda * k as f64) as f32).collect();
    let ks = Tensor::from_vec(ks, (1, options, 1, 1), c.device())?;
    let k = ks.broadcast_sub(c)?.argmax_keepdim(1)?.to_dtype(DType::F32)?;
    Ok((k.reshape((b, h, w))? * mask)?)
}

/// `[B, 64, 64]`: 0 where the input shows the cell occupied now, 1 elsewhere,
/// as [`eomap::raster::Raster::known_occupied`] (drivable ≤ 0 or prior = 127).
pub fn free_mask(input: &Tensor) -> Result<Tensor> {
    use eomap::channel;
    let plane = |c: usize| -> Result<Tensor> { Ok(input.narrow(1, c, 1)?.squeeze(1)?) };
    let drivable = plane(channel::DRIVABLE)?.gt(0.0)?;
    let not_present = plane(channel::PRIOR)?.lt(1.0)?;
    Ok((drivable * not_present)?.to_dtype(DType::F32)?)
}

/// "Same" convolution, stride 1, zero padding, by [`Im2Col`] and a matmul.
///
/// Not `Tensor::conv2d`: candle 0.9.2's CPU conv2d returns wrong values for
/// some shapes of this network (measured against a naive loop: max error 11.3
/// for 16 -> 32 channels at 16x16 with the padding argument, 13.5 for the
/// dilation-8 layer with explicit padding), and the int8 kernel computes the
/// exact convolution. `tests` check this one against a naive loop on every
/// convolution shape of the spec.
pub fn conv2d_same(x: &Tensor, w: &Tensor, dilation: usize) -> Result<Tensor> {
    let (b, _, h, wd) = x.dims4()?;
    let (cout, cin, k, _) = w.dims4()?;
    let cols = x.contiguous()?.apply_op1(Im2Col { kernel: k, dilation })?;
    // The weight layout [cout][cin][ky][kx] is the columns' row order.
    let weights = w
        .reshape((1, cout, cin * k * k))?
        .broadcast_as((b, cout, cin * k * k))?
        .contiguous()?;
    Ok(weights.matmul(&cols)?.reshape((b, cout, h, wd))?)
}

/// The metadata of a safetensors file (what `train` or `margin` recorded), empty if it has none.
pub fn read_metadata(path: &Path) -> Result<HashMap<String, String>> {
    let bytes = crate::io::read_bounded(path, MAX_TENSOR_FILE_BYTES, "weights")?;
    metadata_of(&bytes, path)
}

fn metadata_of(bytes: &[u8], path: &Path) -> Result<HashMap<String, String>> {
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
        .with_context(|| format!("{}: not a safetensors file", path.display()))?;
    Ok(header.metadata().clone().unwrap_or_default())
}

/// Largest magnitude a weight or bias may have. The shipped model's largest is
/// 2.0 (`head.bias`); a value 500 times that is no trained model but damage
/// or divergence, and would make the quantizer's scales meaningless.
pub const MAX_WEIGHT_MAGNITUDE: f32 = 1e3;
/// Largest magnitude an Adam moment in a checkpoint may have: the first
/// moment is a running mean of gradients, the second of squared gradients;
/// a run whose moments reach this has diverged.
pub const MAX_MOMENT_MAGNITUDE: f32 = 1e12;
/// Largest float file read (weights, checkpoints): the model's weights and
/// Adam's two moments are 1.5 MB; anything past this is not one of ours and
/// is refused before it is read whole.
pub const MAX_TENSOR_FILE_BYTES: u64 = 64 << 20;

/// Every tensor of a safetensors file is `F32` (never converted: a tensor
/// stored as another dtype is refused), finite, and within its magnitude
/// bound ([`MAX_WEIGHT_MAGNITUDE`], or [`MAX_MOMENT_MAGNITUDE`] for `adam.*`).
/// Errors name the file and the tensor.
pub fn check_float_tensors(bytes: &[u8], path: &Path) -> Result<()> {
    let tensors = safetensors::SafeTensors::deserialize(bytes)
        .with_context(|| format!("{}: not a safetensors file", path.display()))?;
    for (name, view) in tensors.tensors() {
        if view.dtype() != safetensors::Dtype::F32 {
            bail!(
                "{}: tensor `{name}` is {:?}; eomap reads F32 only and does not convert",
                path.display(),
                view.dtype()
            );
        }
        let bound = if name.starts_with("adam.") {
            MAX_MOMENT_MAGNITUDE
        } else {
            MAX_WEIGHT_MAGNITUDE
        };
        let values = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
        if let Some((at, v)) = values.enumerate().find(|(_, v)| !v.is_finite() || v.abs() > bound) {
            bail!(
                "{}: tensor `{name}` holds {v} at element {at}; values must be finite and within ±{bound:e}",
                path.display()
            );
        }
    }
    Ok(())
}

/// A safetensors file's tensors and metadata, from one read of the file,
/// after [`check_float_tensors`].
pub fn read_safetensors(path: &Path, dev: &Device) -> Result<(HashMap<String, Tensor>, HashMap<String, String>)> {
    let bytes = crate::io::read_bounded(path, MAX_TENSOR_FILE_BYTES, "weights")?;
    let metadata = metadata_of(&bytes, path)?;
    check_float_tensors(&bytes, path)?;
    let tensors = candle_core::safetensors::load_buffer(&bytes, dev)
        .with_context(|| format!("cannot read weights {}", path.display()))?;
    Ok((tensors, metadata))
}

/// Writes named tensors as safetensors, atomically.
pub fn save_tensors(path: &Path, tensors: &[(String, Tensor)], metadata: &HashMap<String, String>) -> Result<()> {
    crate::io::write_bytes(path, &tensors_to_bytes(tensors, metadata)?)
}

/// Named tensors and metadata as the bytes of a safetensors file (all F32).
pub fn tensors_to_bytes(tensors: &[(String, Tensor)], metadata: &HashMap<String, String>) -> Result<Vec<u8>> {
    let data: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
        .iter()
        .map(|(n, t)| {
            let v: Vec<f32> = t.flatten_all()?.to_vec1()?;
            Ok((
                n.clone(),
                v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                t.dims().to_vec(),
            ))
        })
        .collect::<Result<_>>()?;
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = data
        .iter()
        .map(|(n, b, s)| {
            Ok((
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)?,
            ))
        })
        .collect::<Result<_>>()?;
    Ok(safetensors::serialize(views, Some(metadata.clone()))?)
}

/// A batch of rasters as the model's input: `[B, 8, 64, 64]` f32, value / 127.
pub fn input_tensor(rasters: &[&[i8]], dev: &Device) -> Result<Tensor> {
    let data: Vec<f32> = rasters
        .iter()
        .flat_map(|r| r.iter().map(|&v| v as f32 / 127.0))
        .collect();
    Ok(Tensor::from_vec(
        data,
        (rasters.len(), eomap::channel::COUNT, GRID, GRID),
        dev,
    )?)
}

/// Float predictions as `U5F3` bits: `floor(8 · clamp(p, 0, T))`.
pub fn to_bits(steps: &Tensor) -> Result<Vec<Vec<u8>>> {
    let b = steps.dim(0)?;
    let v: Vec<f32> = steps.flatten_all()?.to_vec1()?;
    Ok(v.chunks(GRID * GRID)
        .take(b)
        .map(|c| c.iter().map(|&p| eomap::eom::quantize_time(p).to_bits()).collect())
        .collect())
}
