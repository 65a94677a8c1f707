//! The architecture spec: the one description of the network.
//!
//! [`LAYERS`] lists the layers in execution order. The quantized runtime
//! ([`crate::model`]) walks it, the host tools build the trainable float
//! model from it, the quantizer and the blob follow its order, and
//! [`ARCH_HASH`] fingerprints it so that a blob for another network is
//! refused. Change [`ARCH`] and everything follows.
//!
//! The network is the paper's U-Net, scaled to a microcontroller budget:
//!
//! ```text
//! raster 8@64 ─ enc1 (2 conv) ─────────────────────────────── skip1 8@64 ─┐
//!                 └ pool ─ enc2 (2 conv) ───────────── skip2 16@32 ─┐      │
//!                            └ pool ─ enc3 (2 conv) 32@16           │      │
//!                                       dilated 2, 4, 8 (+ residual)│      │
//!                                       attention: K, Q ─ softmax   │      │
//!                                       F' = W ⊙ F + F              │      │
//!                                       └ up ─ concat ─ dec2 (2 conv)      │
//!                                                        └ up ─ concat ─ dec1 (2 conv) ─ head
//! ```
//!
//! Every layer's output is one tensor, numbered by the layer's index; a
//! layer's `inputs` name earlier layers (or [`INPUT`], the raster). Two
//! inputs to a convolution are concatenated along channels.

use crate::channel;
use crate::geometry::{CELLS, GRID};

/// Sizes of the network; everything else is derived.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ArchSpec {
    /// Channels of the input raster.
    pub input_channels: usize,
    /// Channels at the 64, 32 and 16 cell levels.
    pub widths: [usize; 3],
    /// Dilations of the three bottleneck convolutions.
    pub dilations: [usize; 3],
    /// Channels of the attention unit's K and Q branches.
    pub attention_channels: usize,
}

/// The shipped architecture.
pub const ARCH: ArchSpec = ArchSpec {
    input_channels: channel::COUNT,
    widths: [8, 16, 32],
    dilations: [2, 4, 8],
    attention_channels: 8,
};

/// What a layer computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum LayerKind {
    /// 3x3 or 1x1 convolution with bias, zero-point padding and optional ReLU;
    /// two inputs are concatenated along channels.
    Conv = 1,
    /// 2x2 max-pool, stride 2 (output shares the input's scale).
    MaxPool = 2,
    /// Nearest-neighbour upsampling x2 (output shares the input's scale).
    Upsample = 3,
    /// Element-wise sum of two tensors (the bottleneck's residuals).
    Add = 4,
    /// Attention weights: `W = softmax over positions of Σ_c K_c · Q_c`.
    Softmax = 5,
    /// Attention gate: `F' = W ⊙ F + F`.
    Gate = 6,
    /// 1x1 convolution to one channel, then `min(31 · sigmoid, T)` through a table to the EOM.
    Head = 7,
}

impl LayerKind {
    /// The kind with this `repr(u8)` code.
    pub const fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            1 => Self::Conv,
            2 => Self::MaxPool,
            3 => Self::Upsample,
            4 => Self::Add,
            5 => Self::Softmax,
            6 => Self::Gate,
            7 => Self::Head,
            _ => return None,
        })
    }
}

/// `inputs` entry for the raster.
pub const INPUT: u8 = u8::MAX - 1;
/// `inputs` entry for "no second input".
pub const NONE: u8 = u8::MAX;

/// One layer of the spec.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layer {
    /// What it computes.
    pub kind: LayerKind,
    /// A stable name: also the prefix of its float tensors (`enc1a.weight`).
    pub name: &'static str,
    /// Earlier layers (or [`INPUT`]) it reads; [`NONE`] when unused.
    pub inputs: [u8; 2],
    /// Channels read (both inputs together for a concatenating conv).
    pub in_channels: usize,
    /// Channels written.
    pub out_channels: usize,
    /// Side of the output in cells.
    pub size: usize,
    /// Kernel side (convolutions), else 0.
    pub kernel: usize,
    /// Kernel dilation (convolutions), else 0.
    pub dilation: usize,
    /// ReLU after the convolution.
    pub relu: bool,
}

impl Layer {
    const fn new(
        kind: LayerKind,
        name: &'static str,
        inputs: [u8; 2],
        in_channels: usize,
        out_channels: usize,
        size: usize,
    ) -> Self {
        Self {
            kind,
            name,
            inputs,
            in_channels,
            out_channels,
            size,
            kernel: 0,
            dilation: 0,
            relu: false,
        }
    }

    const fn conv(
        name: &'static str,
        inputs: [u8; 2],
        in_channels: usize,
        out_channels: usize,
        size: usize,
        dilation: usize,
        relu: bool,
    ) -> Self {
        Self {
            kind: LayerKind::Conv,
            name,
            inputs,
            in_channels,
            out_channels,
            size,
            kernel: 3,
            dilation,
            relu,
        }
    }

    /// Weights of a convolution (`out · in · k · k`), else 0.
    pub const fn weight_count(&self) -> usize {
        match self.kind {
            LayerKind::Conv | LayerKind::Head => self.out_channels * self.in_channels * self.kernel * self.kernel,
            _ => 0,
        }
    }

    /// Trainable parameters: weights and biases.
    pub const fn parameters(&self) -> usize {
        match self.kind {
            LayerKind::Conv | LayerKind::Head => self.weight_count() + self.out_channels,
            _ => 0,
        }
    }

    /// Multiply-accumulates of one inference (padding taps included, as usual).
    pub const fn macs(&self) -> usize {
        let cells = self.size * self.size;
        match self.kind {
            LayerKind::Conv | LayerKind::Head => self.weight_count() * cells,
            LayerKind::Softmax => self.in_channels * cells,
            LayerKind::Gate => self.out_channels * cells,
            _ => 0,
        }
    }

    /// Activations (`i16`s) of the output tensor kept in the workspace arena.
    ///
    /// The softmax writes attention weights into their own scratch and the
    /// head writes the caller's [`Eom`](crate::Eom), so both are 0. So is an
    /// upsampling: the convolution that reads it reads its input instead,
    /// each pixel for a 2x2 block ([`crate::ops::conv::Conv::upsampled`]),
    /// so the four-times-larger copy never exists.
    pub const fn output_values(&self) -> usize {
        match self.kind {
            LayerKind::Softmax | LayerKind::Head | LayerKind::Upsample => 0,
            _ => self.out_channels * self.size * self.size,
        }
    }
}

impl ArchSpec {
    /// The layers in execution order.
    pub const fn layers(&self) -> [Layer; LAYER_COUNT] {
        let [w1, w2, w3] = self.widths;
        let [d1, d2, d3] = self.dilations;
        let (g1, g2, g3) = (GRID, GRID / 2, GRID / 4);
        let a = self.attention_channels;
        use LayerKind::*;
        [
            /* 0 */ Layer::conv("enc1a", [INPUT, NONE], self.input_channels, w1, g1, 1, true),
            /* 1 */ Layer::conv("enc1b", [0, NONE], w1, w1, g1, 1, true),
            /* 2 */ Layer::new(MaxPool, "pool1", [1, NONE], w1, w1, g2),
            /* 3 */ Layer::conv("enc2a", [2, NONE], w1, w2, g2, 1, true),
            /* 4 */ Layer::conv("enc2b", [3, NONE], w2, w2, g2, 1, true),
            /* 5 */ Layer::new(MaxPool, "pool2", [4, NONE], w2, w2, g3),
            /* 6 */ Layer::conv("enc3a", [5, NONE], w2, w3, g3, 1, true),
            /* 7 */ Layer::conv("enc3b", [6, NONE], w3, w3, g3, 1, true),
            /* 8 */ Layer::conv("dil1", [7, NONE], w3, w3, g3, d1, true),
            /* 9 */ Layer::new(Add, "res1", [7, 8], w3, w3, g3),
            /* 10 */ Layer::conv("dil2", [9, NONE], w3, w3, g3, d2, true),
            /* 11 */ Layer::new(Add, "res2", [9, 10], w3, w3, g3),
            /* 12 */ Layer::conv("dil3", [11, NONE], w3, w3, g3, d3, true),
            /* 13 */ Layer::new(Add, "res3", [11, 12], w3, w3, g3),
            /* 14 */ Layer::conv("key", [13, NONE], w3, a, g3, 1, false),
            /* 15 */ Layer::conv("query", [13, NONE], w3, a, g3, 1, false),
            /* 16 */ Layer::new(Softmax, "softmax", [14, 15], a, 1, g3),
            /* 17 */ Layer::new(Gate, "gate", [13, 16], w3, w3, g3),
            /* 18 */ Layer::new(Upsample, "up2", [17, NONE], w3, w3, g2),
            /* 19 */ Layer::conv("dec2a", [4, 18], w2 + w3, w2, g2, 1, true),
            /* 20 */ Layer::conv("dec2b", [19, NONE], w2, w2, g2, 1, true),
            /* 21 */ Layer::new(Upsample, "up1", [20, NONE], w2, w2, g1),
            /* 22 */ Layer::conv("dec1a", [1, 21], w1 + w2, w1, g1, 1, true),
            /* 23 */ Layer::conv("dec1b", [22, NONE], w1, w1, g1, 1, true),
            /* 24 */
            Layer {
                kind: Head,
                name: "head",
                inputs: [23, NONE],
                in_channels: w1,
                out_channels: 1,
                size: g1,
                kernel: 1,
                dilation: 1,
                relu: false,
            },
        ]
    }

    /// Trainable parameters of the whole network.
    pub const fn parameters(&self) -> usize {
        let layers = self.layers();
        let mut total = 0;
        let mut i = 0;
        while i < LAYER_COUNT {
            total += layers[i].parameters();
            i += 1;
        }
        total
    }

    /// Multiply-accumulates of one inference.
    pub const fn macs(&self) -> usize {
        let layers = self.layers();
        let mut total = 0;
        let mut i = 0;
        while i < LAYER_COUNT {
            total += layers[i].macs();
            i += 1;
        }
        total
    }

    /// FNV-1a hash of every field of every layer (names included): the blob's architecture check.
    pub const fn hash(&self) -> u32 {
        const fn eat(mut h: u32, v: usize) -> u32 {
            let bytes = (v as u32).to_le_bytes();
            let mut i = 0;
            while i < 4 {
                h ^= bytes[i] as u32;
                h = h.wrapping_mul(0x0100_0193);
                i += 1;
            }
            h
        }
        let layers = self.layers();
        let mut h = eat(0x811c_9dc5, self.input_channels);
        let mut i = 0;
        while i < LAYER_COUNT {
            let l = &layers[i];
            let name = l.name.as_bytes();
            let mut j = 0;
            while j < name.len() {
                h = eat(h, name[j] as usize);
                j += 1;
            }
            h = eat(h, l.kind as usize);
            h = eat(h, l.inputs[0] as usize);
            h = eat(h, l.inputs[1] as usize);
            h = eat(h, l.in_channels);
            h = eat(h, l.out_channels);
            h = eat(h, l.size);
            h = eat(h, l.kernel);
            h = eat(h, l.dilation);
            h = eat(h, l.relu as usize);
            i += 1;
        }
        h
    }
}

/// Number of layers of the spec.
pub const LAYER_COUNT: usize = 25;
/// The shipped layers in execution order.
pub const LAYERS: [Layer; LAYER_COUNT] = ARCH.layers();
/// Fingerprint of [`LAYERS`], recorded in every blob.
pub const ARCH_HASH: u32 = ARCH.hash();
/// Trainable parameters of the shipped network.
pub const PARAMETERS: usize = ARCH.parameters();
/// Multiply-accumulates per inference of the shipped network.
pub const MACS: usize = ARCH.macs();
/// Index of the softmax layer (its weights live in their own scratch).
pub const SOFTMAX_LAYER: usize = 16;
/// Index of the head, the last layer.
pub const HEAD_LAYER: usize = LAYER_COUNT - 1;

/// What the head predicts. The body of the network is the same for both,
/// so [`ARCH_HASH`] covers both; a blob's head record says which it holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum HeadKind {
    /// The map itself: one logit per cell, `min(31 · sigmoid, T)` steps
    /// (the paper's head, [`crate::ops::head`]).
    Map,
    /// The distribution of the earliest arrival: [`CDF_BINS`] logits per
    /// cell, bin `j` the log-odds of `Pr(E <= j)`, and the map the step that
    /// is best at a trade-off `λ` between missing and aggressiveness
    /// ([`crate::ops::cdf_head`]). One model serves every operating point.
    Distribution,
}

/// Bins of the distributional head: one per step of the horizon.
pub const CDF_BINS: usize = crate::geometry::T;

/// The head layer of the spec for a kind of head: [`LAYERS`]' last layer,
/// with [`CDF_BINS`] output channels for [`HeadKind::Distribution`].
pub const fn head_layer(kind: HeadKind) -> Layer {
    let mut layer = LAYERS[HEAD_LAYER];
    if matches!(kind, HeadKind::Distribution) {
        layer.out_channels = CDF_BINS;
    }
    layer
}

/// The spec layer `index` for a network with a `head` head.
pub const fn layer_with_head(index: usize, head: HeadKind) -> Layer {
    if index == HEAD_LAYER {
        head_layer(head)
    } else {
        LAYERS[index]
    }
}

/// Multiply-accumulates per inference of the network with a distributional head.
pub const DISTRIBUTION_MACS: usize = MACS - LAYERS[HEAD_LAYER].macs() + head_layer(HeadKind::Distribution).macs();
/// Multiply-accumulates per inference of the network with a `head` head.
pub const fn macs_with(head: HeadKind) -> usize {
    match head {
        HeadKind::Map => MACS,
        HeadKind::Distribution => DISTRIBUTION_MACS,
    }
}

/// Trainable parameters of the network with a distributional head.
pub const DISTRIBUTION_PARAMETERS: usize =
    PARAMETERS - LAYERS[HEAD_LAYER].parameters() + head_layer(HeadKind::Distribution).parameters();
/// Positions the attention softmax runs over (the bottleneck's cells).
pub const ATTENTION_POSITIONS: usize = LAYERS[SOFTMAX_LAYER].size * LAYERS[SOFTMAX_LAYER].size;

// The contract's budget, checked at compile time.
const _: () = assert!(MACS <= 40_000_000, "over the MAC budget");
const _: () = assert!(PARAMETERS <= 200_000, "over the parameter budget");
const _: () = assert!(
    DISTRIBUTION_MACS <= 40_000_000,
    "the distributional head is over the MAC budget"
);
const _: () = assert!(
    DISTRIBUTION_PARAMETERS <= 200_000,
    "the distributional head is over the parameter budget"
);
const _: () = assert!(matches!(LAYERS[HEAD_LAYER].kind, LayerKind::Head) && LAYERS[HEAD_LAYER].out_channels == 1);
// The workspace's share of the firmware's 224 KiB of RAM (beside it the
// raster's 32 KiB, the map's 4 KiB, the scene's 46 KiB and the stack; the
// firmware asserts the sum).
const _: () = assert!(
    ARENA_BYTES + 6 * ATTENTION_POSITIONS <= 130 * 1024,
    "over the workspace budget"
);
const _: () = assert!(CELLS == GRID * GRID);
// The memory plan is within 1.1x of the least any plan can use.
const _: () = assert!(ARENA_VALUES * 10 <= PEAK_LIVE_VALUES * 11, "memory plan too loose");

/// Whether layer `i` reads the output of `layer`.
const fn reads(i: usize, layer: usize) -> bool {
    LAYERS[i].inputs[0] as usize == layer || LAYERS[i].inputs[1] as usize == layer
}

/// The last layer that reads the output of `layer` (itself when none does).
/// An upsampling has no tensor of its own (see [`Layer::output_values`]): the
/// layers that read it read its input, so they are its input's readers too.
pub const fn last_use(layer: usize) -> usize {
    let mut last = layer;
    let mut i = layer + 1;
    while i < LAYER_COUNT {
        if reads(i, layer) {
            let through = if matches!(LAYERS[i].kind, LayerKind::Upsample) {
                last_use(i)
            } else {
                i
            };
            if through > last {
                last = through;
            }
        }
        i += 1;
    }
    last
}

/// Whether the `inputs` entry `slot` names an upsampling layer (which has no
/// tensor of its own: its reader reads it through, see [`stored_input`]).
pub const fn is_upsampling(slot: u8) -> bool {
    (slot as usize) < LAYER_COUNT && matches!(LAYERS[slot as usize].kind, LayerKind::Upsample)
}

/// The layer whose tensor holds what `layer` reads as input number `part`:
/// the input itself, or for an upsampling the upsampling's input.
pub const fn stored_input(layer: usize, part: usize) -> u8 {
    let input = LAYERS[layer].inputs[part];
    if is_upsampling(input) {
        LAYERS[input as usize].inputs[0]
    } else {
        input
    }
}

// Only a convolution can read through an upsampling, and an upsampling reads a stored tensor.
const _: () = {
    let mut i = 0;
    while i < LAYER_COUNT {
        let mut part = 0;
        while part < 2 {
            if is_upsampling(LAYERS[i].inputs[part]) {
                assert!(
                    matches!(LAYERS[i].kind, LayerKind::Conv),
                    "an upsampling read by a non-convolution"
                );
                let source = LAYERS[i].inputs[part] as usize;
                assert!(!matches!(
                    LAYERS[LAYERS[source].inputs[0] as usize].kind,
                    LayerKind::Upsample
                ));
            }
            part += 1;
        }
        i += 1;
    }
};

/// Two outputs are alive at the same time (their lifetimes, from the producing
/// layer to the last reader, intersect).
pub const fn overlap_in_time(a: usize, b: usize) -> bool {
    a <= last_use(b) && b <= last_use(a)
}

/// Output activations alive while layer `step` runs, each output in a tensor
/// of its own: from its layer to its last reader.
const fn live_at(step: usize) -> usize {
    let mut live = 0;
    let mut t = 0;
    while t <= step {
        if last_use(t) >= step {
            live += LAYERS[t].output_values();
        }
        t += 1;
    }
    live
}

/// Activations of the kernel rows of upsampled inputs that convolution
/// `layer` keeps written out while it runs ([`crate::ops::conv`]'s kept
/// rows): `kernel` rows of side `size` of each input it reads through an
/// upsampling, for kernels up to 3 (wider ones read tap by tap); else 0.
pub const fn kept_row_values(layer: usize) -> usize {
    let l = &LAYERS[layer];
    if !matches!(l.kind, LayerKind::Conv) || l.kernel > 3 {
        return 0;
    }
    let mut values = 0;
    let mut part = 0;
    while part < 2 {
        if is_upsampling(l.inputs[part]) {
            values += l.kernel * l.size * LAYERS[l.inputs[part] as usize].out_channels;
        }
        part += 1;
    }
    values
}

/// Activations of the output rows a convolution writing over its input
/// holds back: output row `y` may overwrite input row `y` only once no later
/// output row reads it, `kernel / 2 · dilation` rows on, so that many rows
/// and the one being computed wait in scratch. An addition holds none (each
/// output reads only its own element).
pub const fn held_row_values(layer: usize) -> usize {
    let l = &LAYERS[layer];
    match l.kind {
        LayerKind::Conv => (l.kernel / 2 * l.dilation + 1) * l.size * l.out_channels,
        _ => 0,
    }
}

/// The stored input `layer` can write its output over, or [`NONE`]: its
/// first input, when this layer is the input's last reader, the output has
/// exactly the input's shape, and the layer is a convolution (reading that
/// input as it is, not through an upsampling) or an addition. The output
/// then takes the input's place and no arena is needed for it.
const fn overwritable_input(layer: usize) -> u8 {
    let l = &LAYERS[layer];
    let first = l.inputs[0];
    let fits = matches!(l.kind, LayerKind::Conv | LayerKind::Add)
        && (first as usize) < LAYER_COUNT
        && !is_upsampling(first)
        && stored_input(layer, 1) != first
        && last_use(first as usize) == layer
        && LAYERS[first as usize].size == l.size
        && LAYERS[first as usize].out_channels == l.out_channels
        && LAYERS[first as usize].output_values() == l.output_values();
    if fits {
        first
    } else {
        NONE
    }
}

/// Arena activations step `step` needs with every output in a tensor of its
/// own: the live outputs, the layer's kept rows, and at step 0 the raster copy.
const fn need_apart(step: usize) -> usize {
    let raster = if step == 0 { RASTER_VALUES } else { 0 };
    live_at(step) + kept_row_values(step) + raster
}

/// What writing layer `step`'s output over its input saves at its step: its
/// output, less the rows it holds back.
const fn overwrite_saving(step: usize) -> usize {
    if overwritable_input(step) == NONE {
        0
    } else {
        LAYERS[step].output_values().saturating_sub(held_row_values(step))
    }
}

/// The most any step needs when every layer that can write over its input
/// does: what the arena cannot go below with these lifetimes.
const OVERWRITE_FLOOR: usize = {
    let mut floor = 0;
    let mut step = 0;
    while step < LAYER_COUNT {
        let need = need_apart(step) - overwrite_saving(step);
        if need > floor {
            floor = need;
        }
        step += 1;
    }
    floor
};

/// For each layer, the input its output is written over, or [`NONE`].
///
/// A layer writes over its input (see `overwritable_input`) only where its
/// step would otherwise need more arena than the floor some other step
/// needs anyway (`OVERWRITE_FLOOR`, the most any step needs when every layer
/// that can write over its input does): writing over costs a copy of the
/// output (a convolution's rows wait in scratch) and saves nothing
/// elsewhere. For the shipped spec: the three residual additions and the
/// first convolution of each decoder level, which writes over its skip input.
pub const OVERWRITES: [u8; LAYER_COUNT] = {
    let mut over = [NONE; LAYER_COUNT];
    let mut step = 0;
    while step < LAYER_COUNT {
        if overwrite_saving(step) > 0 && need_apart(step) > OVERWRITE_FLOOR {
            over[step] = overwritable_input(step);
        }
        step += 1;
    }
    over
};

/// Scratch activations of layer `layer` in the arena while it runs: its
/// kept rows, and the rows it holds back if it writes over its input.
pub const SCRATCH_VALUES: [usize; LAYER_COUNT] = {
    let mut scratch = [0; LAYER_COUNT];
    let mut i = 0;
    while i < LAYER_COUNT {
        let held = if OVERWRITES[i] == NONE { 0 } else { held_row_values(i) };
        scratch[i] = kept_row_values(i) + held;
        i += 1;
    }
    scratch
};

/// The layer whose storage holds `layer`'s output: itself, or the start
/// of the chain of outputs written over one another.
pub const fn storage_of(layer: usize) -> usize {
    let mut at = layer;
    while (OVERWRITES[at] as usize) < LAYER_COUNT {
        at = OVERWRITES[at] as usize;
    }
    at
}

/// The last step the storage of `layer`'s output is needed: the last reader
/// of the last output written over it.
const fn storage_last_use(layer: usize) -> usize {
    let mut i = layer + 1;
    while i < LAYER_COUNT {
        if OVERWRITES[i] as usize == layer {
            return storage_last_use(i);
        }
        i += 1;
    }
    last_use(layer)
}

/// What the planner places: each layer's output storage (`0..LAYER_COUNT`,
/// empty for an output written over its input), each layer's scratch
/// (`LAYER_COUNT..2 · LAYER_COUNT`), and the raster copy (the last).
const ITEMS: usize = 2 * LAYER_COUNT + 1;

/// Activations of planner item `item`.
const fn item_values(item: usize) -> usize {
    if item < LAYER_COUNT {
        if OVERWRITES[item] == NONE {
            LAYERS[item].output_values()
        } else {
            0
        }
    } else if item < 2 * LAYER_COUNT {
        SCRATCH_VALUES[item - LAYER_COUNT]
    } else {
        RASTER_VALUES
    }
}

/// First and last step planner item `item` is alive.
const fn item_lifetime(item: usize) -> (usize, usize) {
    if item < LAYER_COUNT {
        (item, storage_last_use(item))
    } else if item < 2 * LAYER_COUNT {
        (item - LAYER_COUNT, item - LAYER_COUNT)
    } else {
        (0, 0)
    }
}

/// Whether two planner items are alive at a common step.
const fn items_overlap(a: usize, b: usize) -> bool {
    let ((a0, a1), (b0, b1)) = (item_lifetime(a), item_lifetime(b));
    a0 <= b1 && b0 <= a1
}

/// Largest sum of arena activations alive at once (output storage, scratch,
/// the raster copy): no placement of them can use less arena.
pub const PEAK_LIVE_VALUES: usize = {
    let mut peak = 0;
    let mut step = 0;
    while step < LAYER_COUNT {
        let mut live = 0;
        let mut item = 0;
        while item < ITEMS {
            let (first, last) = item_lifetime(item);
            if first <= step && step <= last {
                live += item_values(item);
            }
            item += 1;
        }
        if live > peak {
            peak = live;
        }
        step += 1;
    }
    peak
};

/// Offset of every planner item in the arena.
///
/// Planned at compile time the way TFLite Micro's greedy planner does it:
/// items are placed largest first, each at the lowest offset where it
/// overlaps no already placed item that is alive at the same time.
const ITEM_OFFSETS: [usize; ITEMS] = {
    // Placement order: by size, descending; ties by item index.
    let mut order = [0usize; ITEMS];
    let mut i = 0;
    while i < ITEMS {
        order[i] = i;
        i += 1;
    }
    let mut i = 0;
    while i < ITEMS {
        let mut j = i + 1;
        while j < ITEMS {
            if item_values(order[j]) > item_values(order[i]) {
                let t = order[i];
                order[i] = order[j];
                order[j] = t;
            }
            j += 1;
        }
        i += 1;
    }
    let mut offsets = [0usize; ITEMS];
    let mut placed = [false; ITEMS];
    let mut k = 0;
    while k < ITEMS {
        let t = order[k];
        let values = item_values(t);
        // Candidates: 0, and the end of every placed item alive with `t`.
        let mut best = usize::MAX;
        let mut c = 0;
        while c <= ITEMS {
            let candidate = if c == ITEMS {
                0
            } else if placed[c] && items_overlap(c, t) {
                offsets[c] + item_values(c)
            } else {
                c += 1;
                continue;
            };
            let mut fits = true;
            let mut o = 0;
            while o < ITEMS {
                if placed[o] && items_overlap(o, t) {
                    let (start, end) = (offsets[o], offsets[o] + item_values(o));
                    if candidate < end && start < candidate + values {
                        fits = false;
                    }
                }
                o += 1;
            }
            if fits && candidate < best {
                best = candidate;
            }
            c += 1;
        }
        offsets[t] = if values == 0 { 0 } else { best };
        placed[t] = values != 0;
        k += 1;
    }
    offsets
};

/// Offset of each layer's output in the arena (an output written over its
/// input at that input's: [`storage_of`]).
pub const PLAN: [usize; LAYER_COUNT] = {
    let mut plan = [0usize; LAYER_COUNT];
    let mut i = 0;
    while i < LAYER_COUNT {
        plan[i] = ITEM_OFFSETS[storage_of(i)];
        i += 1;
    }
    plan
};

/// Offset of each layer's scratch ([`SCRATCH_VALUES`]) in the arena.
pub const SCRATCH_AT: [usize; LAYER_COUNT] = {
    let mut at = [0usize; LAYER_COUNT];
    let mut i = 0;
    while i < LAYER_COUNT {
        at[i] = ITEM_OFFSETS[LAYER_COUNT + i];
        i += 1;
    }
    at
};

/// Activations (`i16`s) the arena holds, per the plan.
pub const ARENA_VALUES: usize = {
    let mut end = 0;
    let mut item = 0;
    while item < ITEMS {
        let e = ITEM_OFFSETS[item] + item_values(item);
        if e > end {
            end = e;
        }
        item += 1;
    }
    end
};

/// Bytes of the arena: two per activation.
pub const ARENA_BYTES: usize = 2 * ARENA_VALUES;

/// Activations of the raster as the first layer reads it (channels-last).
pub const RASTER_VALUES: usize = ARCH.input_channels * CELLS;

/// Where inference puts the channels-last copy of the raster: planned like
/// any output, alive during the first layer only.
pub const RASTER_AT: usize = ITEM_OFFSETS[ITEMS - 1];
const _: () = assert!(LAYERS[0].inputs[0] == INPUT && LAYERS[0].inputs[1] == NONE);

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;
    use std::{vec, vec::Vec};

    #[test]
    fn inputs_come_first_and_shapes_chain() {
        for (i, layer) in LAYERS.iter().enumerate() {
            let mut channels = 0;
            for &input in layer.inputs.iter().filter(|&&x| x != NONE) {
                if input == INPUT {
                    channels += ARCH.input_channels;
                    continue;
                }
                assert!((input as usize) < i, "{}", layer.name);
                let from = &LAYERS[input as usize];
                let expected_size = match layer.kind {
                    LayerKind::MaxPool => from.size / 2,
                    LayerKind::Upsample => from.size * 2,
                    _ => from.size,
                };
                assert_eq!(layer.size, expected_size, "{}", layer.name);
                channels += from.out_channels;
            }
            match layer.kind {
                // Add and gate read two tensors of the same channels; softmax reads K and Q.
                LayerKind::Add | LayerKind::Gate | LayerKind::Softmax => {}
                _ => assert_eq!(layer.in_channels, channels, "{}", layer.name),
            }
        }
        assert_eq!(LAYERS[SOFTMAX_LAYER].kind, LayerKind::Softmax);
    }

    #[test]
    fn plan_never_overlaps_live_tensors() {
        // Every region alive at each step: output storage, scratch, the raster copy.
        for step in 0..LAYER_COUNT {
            let mut regions = vec![];
            for layer in 0..LAYER_COUNT {
                let storage = storage_of(layer);
                assert_eq!(PLAN[layer], PLAN[storage]);
                let alive = layer <= step && step <= storage_last_use(layer);
                if storage == layer && LAYERS[layer].output_values() > 0 && alive {
                    regions.push((LAYERS[layer].name, PLAN[layer], LAYERS[layer].output_values()));
                }
                if layer == step && SCRATCH_VALUES[layer] > 0 {
                    regions.push(("scratch", SCRATCH_AT[layer], SCRATCH_VALUES[layer]));
                }
            }
            if step == 0 {
                regions.push(("raster", RASTER_AT, RASTER_VALUES));
            }
            for (i, a) in regions.iter().enumerate() {
                assert!(a.1 + a.2 <= ARENA_VALUES, "{} at step {step}", a.0);
                for b in &regions[..i] {
                    assert!(
                        a.1 + a.2 <= b.1 || b.1 + b.2 <= a.1,
                        "{} and {} at step {step}",
                        a.0,
                        b.0
                    );
                }
            }
        }
    }

    #[test]
    fn outputs_written_over_their_input_take_its_shape_and_end_it() {
        for (layer, &over) in OVERWRITES.iter().enumerate() {
            if over == NONE {
                continue;
            }
            let (l, input) = (&LAYERS[layer], &LAYERS[over as usize]);
            assert_eq!(l.inputs[0], over, "{}", l.name);
            assert_eq!(last_use(over as usize), layer, "{}", l.name);
            assert_eq!(l.output_values(), input.output_values(), "{}", l.name);
            assert_eq!(PLAN[layer], PLAN[over as usize], "{}", l.name);
        }
        // The shipped spec: the residual additions and each decoder level's first convolution.
        let names: Vec<_> = (0..LAYER_COUNT)
            .filter(|&i| OVERWRITES[i] != NONE)
            .map(|i| LAYERS[i].name)
            .collect();
        assert_eq!(names, ["res1", "res2", "res3", "dec2a", "dec1a"]);
        assert_eq!(PEAK_LIVE_VALUES, OVERWRITE_FLOOR);
    }

    #[test]
    fn hash_sees_every_change() {
        let mut other = ARCH;
        other.attention_channels = 4;
        assert_ne!(other.hash(), ARCH_HASH);
        other = ARCH;
        other.dilations = [2, 4, 6];
        assert_ne!(other.hash(), ARCH_HASH);
    }
}
