//! Inference: the spec's layers, one after another, in a caller-owned workspace.
//!
//! ## Memory plan
//! Every layer's output (channels-last, `[H][W][C]`, one `i16` per
//! activation of the blob's width) lives in one arena at the offset
//! [`arch::PLAN`] gives it, computed at compile time from the spec: the
//! planner places each output, each layer's scratch and the raster copy
//! largest first, each at the lowest offset where it overlaps nothing alive
//! at the same time (TFLite Micro's greedy planner). The arena holds
//! [`arch::ARENA_VALUES`]; no placement can use less than
//! [`arch::PEAK_LIVE_VALUES`], the most ever alive at once.
//!
//! Where a step would need more than that floor, the layer writes its
//! output over its first input, whose last reader it is
//! ([`arch::OVERWRITES`]): the residual additions (each element read, then
//! written) and the first convolution of each decoder level, over its skip
//! input (each output row held back in scratch until no later row reads the
//! input row beneath, [`conv::conv2d_over_first`]). That takes the arena
//! from the decoder's last concatenation (skip1, the dec2 output and the
//! dec1a output: 81,920 activations) to 65,536, the bottleneck's three
//! 16-cell tensors beside both skips, which no writing over can lower.
//!
//! Skip connections are not copied: a convolution with two inputs
//! reads them as their channel concatenation. Nor are the upsamplings
//! written out: the convolution after each reads its input through it
//! ([`conv::Conv::upsampled`]), so an upsampling layer has no tensor, and
//! [`Workspace::output`] and the observer see it empty. A convolution
//! reading through an upsampling keeps the kernel rows it reads written out
//! in its scratch in the arena. Besides the arena the
//! workspace holds the attention softmax's logits (`i32`) and weights (Q15),
//! one per bottleneck cell. The raster and the [`Eom`] belong to the caller;
//! the first layer reads a channels-last copy of the raster that inference
//! writes into arena values alive only during the first layer ([`arch::RASTER_AT`]).

use crate::arch::{
    self, HeadKind, LayerKind, ARENA_VALUES, ATTENTION_POSITIONS, INPUT, LAYERS, NONE, OVERWRITES, PLAN, RASTER_AT,
    RASTER_VALUES, SCRATCH_AT, SCRATCH_VALUES,
};
use crate::blob::{LayerRecord, Weights};
use crate::channel;
use crate::eom::Eom;
use crate::error::Error;
use crate::ops::{add, attention, cdf_head, conv, floor, head, pool, ActivationBits, Layout};
use crate::raster::Raster;
use fixed::types::U5F3;

/// Scratch for one inference, sized at compile time. `const`-constructible,
/// so firmware can keep it in a `static`; reused by every call.
// `repr(C)`: a fixed layout of plain integer arrays (every bit pattern valid), so
// C callers (`eomap-ffi`) can hand over storage of their own.
#[derive(Clone)]
#[repr(C)]
pub struct Workspace {
    arena: [i16; ARENA_VALUES],
    logits: [i32; ATTENTION_POSITIONS],
    attention: [u16; ATTENTION_POSITIONS],
}

/// Bytes of a [`Workspace`]: all the RAM inference needs besides the raster,
/// the [`Eom`] and a small stack.
pub const WORKSPACE_BYTES: usize = core::mem::size_of::<Workspace>();

impl Default for Workspace {
    fn default() -> Self {
        Self::new()
    }
}

impl Workspace {
    /// A zeroed workspace.
    pub const fn new() -> Self {
        Self {
            arena: [0; ARENA_VALUES],
            logits: [0; ATTENTION_POSITIONS],
            attention: [0; ATTENTION_POSITIONS],
        }
    }

    /// The output of `layer` as left by the last inference, while its
    /// arena region has not been reused by a later layer (see
    /// [`arch::last_use`]; an output written over, [`arch::OVERWRITES`], is
    /// gone once its last reader has run).
    /// For tools that compare activations; empty for layers without one.
    pub fn output(&self, layer: usize) -> &[i16] {
        let bytes = LAYERS.get(layer).map_or(0, |l| l.output_values());
        let start = PLAN.get(layer).copied().unwrap_or(0);
        self.arena.get(start..start + bytes).unwrap_or(&[])
    }

    /// The attention weights of the last inference (Q15, one per bottleneck cell).
    pub fn attention(&self) -> &[u16] {
        &self.attention
    }
}

/// Where the distributional head decides: the trade-off `λ` (`Q24`) and
/// the tie margin ([`cdf_head`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Decision {
    /// `λ` ([`cdf_head::valid_tradeoff`]).
    pub tradeoff: i32,
    /// The tie margin ([`cdf_head::TieMargin::is_valid`]).
    pub tie_margin: cdf_head::TieMargin,
}

/// A network ready to run: the checked weights.
#[derive(Clone, Copy, Debug)]
pub struct Model<'a> {
    weights: Weights<'a>,
}

fn range_of(layer: usize) -> (usize, usize) {
    let start = PLAN.get(layer).copied().unwrap_or(0);
    (start, start + LAYERS.get(layer).map_or(0, |l| l.output_values()))
}

/// Splits the arena into the output region and (shared) input regions,
/// which the plan guarantees are disjoint: [`carve`] for the common case
/// of a layer without scratch, in a form the compiler sees through (on the
/// Cortex-M7, `pool1` takes 178,720 instructions after it and 192,000
/// after [`carve`]).
fn split<'w>(
    arena: &'w mut [i16],
    out: (usize, usize),
    inputs: [(usize, usize); 2],
) -> Result<(&'w mut [i16], [&'w [i16]; 2]), Error> {
    let (left, rest) = arena.split_at_mut_checked(out.0).ok_or(Error::Shape)?;
    let (output, right) = rest.split_at_mut_checked(out.1 - out.0).ok_or(Error::Shape)?;
    let (left, right): (&[i16], &[i16]) = (left, right);
    let pick = |(s, e): (usize, usize)| -> Result<&'w [i16], Error> {
        if s == e {
            Ok(&[])
        } else if e <= out.0 {
            left.get(s..e).ok_or(Error::Shape)
        } else if s >= out.1 {
            right.get(s - out.1..e - out.1).ok_or(Error::Shape)
        } else {
            Err(Error::Shape)
        }
    };
    Ok((output, [pick(inputs[0])?, pick(inputs[1])?]))
}

/// Disjoint regions `ranges` (`start..end` in activations) of the arena,
/// each mutable; [`Error::Shape`] if two non-empty ones overlap or one is
/// out of the arena. The plan guarantees the regions of one layer are
/// disjoint; this proves it to the borrow checker.
fn carve<'w, const N: usize>(arena: &'w mut [i16], ranges: [(usize, usize); N]) -> Result<[&'w mut [i16]; N], Error> {
    let mut regions: [&'w mut [i16]; N] = core::array::from_fn(|_| <&mut [i16]>::default());
    let (mut rest, mut cursor) = (arena, 0);
    let mut taken = [false; N];
    // The non-empty ranges in the order they start, each cut off what is left.
    while let Some((i, (start, end))) = ranges
        .iter()
        .copied()
        .enumerate()
        .filter(|&(i, (start, end))| start != end && !taken.get(i).copied().unwrap_or(true))
        .min_by_key(|&(_, (start, _))| start)
    {
        let (Some(region), Some(done)) = (regions.get_mut(i), taken.get_mut(i)) else {
            return Err(Error::Shape);
        };
        *done = true;
        let gap = start.checked_sub(cursor).ok_or(Error::Shape)?;
        let len = end.checked_sub(start).ok_or(Error::Shape)?;
        let (_, tail) = core::mem::take(&mut rest)
            .split_at_mut_checked(gap)
            .ok_or(Error::Shape)?;
        let (piece, tail) = tail.split_at_mut_checked(len).ok_or(Error::Shape)?;
        (*region, rest, cursor) = (piece, tail, end);
    }
    Ok(regions)
}

/// The op parameters of a spec layer from its blob record: the one place that
/// maps records to ops, for inference, the reference interpreter in the tests
/// and the benchmarks.
pub mod params {
    use super::*;

    /// A convolution's parameters, its activations `activations` wide.
    pub fn conv<'a>(layer: &arch::Layer, r: &LayerRecord<'a>, activations: ActivationBits) -> conv::Conv<'a> {
        let conv = r.conv();
        conv::Conv {
            in_channels: layer.in_channels,
            out_channels: layer.out_channels,
            size: layer.size,
            kernel: layer.kernel,
            dilation: layer.dilation,
            input_layout: if layer.inputs[0] == INPUT {
                Layout::ChannelsFirst
            } else {
                Layout::ChannelsLast
            },
            input_zero_point: conv.input_zero_point,
            output_zero_point: conv.output_zero_point,
            relu: layer.relu,
            activations,
            upsampled: layer.inputs.map(arch::is_upsampling),
            weights: conv.weights,
            bias: conv.bias,
            requant: conv.requant,
        }
    }

    /// An addition's parameters.
    pub fn add(r: &LayerRecord<'_>, activations: ActivationBits) -> add::Add {
        r.add(activations)
    }

    /// The attention softmax's parameters.
    pub fn softmax<'a>(
        layer: &arch::Layer,
        r: &LayerRecord<'a>,
        activations: ActivationBits,
    ) -> attention::Softmax<'a> {
        let softmax = r.softmax();
        attention::Softmax {
            channels: layer.in_channels,
            positions: ATTENTION_POSITIONS,
            key_zero_point: softmax.key_zero_point,
            query_zero_point: softmax.query_zero_point,
            index_requant: softmax.index_requant,
            table: softmax.table,
            activations,
        }
    }

    /// The attention gate's parameters.
    pub fn gate(r: &LayerRecord<'_>, activations: ActivationBits) -> attention::Gate {
        let gate = r.gate();
        attention::Gate {
            zero_point: gate.input_zero_point,
            out_zero_point: gate.output_zero_point,
            requant: gate.requant,
            activations,
        }
    }

    /// The head's parameters.
    pub fn head<'a>(layer: &arch::Layer, r: &LayerRecord<'a>, activations: ActivationBits) -> head::Head<'a> {
        let h = r.head();
        head::Head {
            in_channels: layer.in_channels,
            input_zero_point: h.input_zero_point,
            activations,
            index_zero_point: h.index_zero_point,
            weights: h.weights,
            bias: h.bias,
            requant: h.requant,
            table: h.table,
        }
    }

    /// The distributional head's parameters.
    pub fn cdf_head<'a>(
        layer: &arch::Layer,
        r: &LayerRecord<'a>,
        activations: ActivationBits,
    ) -> cdf_head::CdfHead<'a> {
        let cdf = r.cdf_head();
        cdf_head::CdfHead {
            in_channels: layer.in_channels,
            input_zero_point: cdf.head.input_zero_point,
            activations,
            index_zero_point: cdf.head.index_zero_point,
            weights: cdf.head.weights,
            bias: cdf.head.bias,
            requant: cdf.head.requant,
            table: cdf.head.table,
            table_format: cdf.table_format,
            tradeoff: cdf.tradeoff,
            tie_margin: cdf.tie_margin,
            prior_offsets: cdf.prior_offsets,
        }
    }
}

/// Sets to 0 the cells `raster` already shows occupied now
/// ([`Raster::known_occupied`]): ground truth is 0 there by definition, so the
/// network need not learn it, and the float model does the same.
pub fn clear_known_occupied(raster: &Raster, eom: &mut Eom) {
    for (i, cell) in eom.cells_mut().iter_mut().enumerate() {
        if raster.known_occupied(i) {
            *cell = U5F3::ZERO;
        }
    }
}

impl<'a> Model<'a> {
    /// A model over parsed weights.
    pub const fn new(weights: Weights<'a>) -> Self {
        Self { weights }
    }

    /// The weights it runs.
    pub fn weights(&self) -> &Weights<'a> {
        &self.weights
    }

    /// Runs the network on `raster` and writes the earliest occupancy map to `out`.
    ///
    /// Cells the raster already shows as occupied ([`Raster::known_occupied`])
    /// are 0 whatever the network says, as in the float model.
    ///
    /// Only integer arithmetic; the same bytes on every target. With weights
    /// from [`Weights::parse`] it does not fail: an error would mean a shape
    /// bug in the kernel, and is reported rather than panicking.
    pub fn predict(&self, raster: &Raster, ws: &mut Workspace, out: &mut Eom) -> Result<(), Error> {
        self.predict_observed(raster, ws, out, |_, _| {})
    }

    /// After [`Model::predict`] on `raster` with `ws`, the map at another
    /// trade-off `tradeoff` (`Q24`) without running the network again:
    /// the map [`Weights::with_tradeoff`] then `predict` would give, from the
    /// head's input the workspace still holds. For tools that read a whole
    /// curve; [`Error::BadTradeoff`] for a map head or a `tradeoff` out of range.
    pub fn map_at_tradeoff(&self, raster: &Raster, ws: &Workspace, tradeoff: i32, out: &mut Eom) -> Result<(), Error> {
        let tie_margin = self.weights.tie_margin().unwrap_or_default();
        self.map_at_decision(raster, ws, Decision { tradeoff, tie_margin }, out)
    }

    /// [`Model::map_at_tradeoff`] at another trade-off and tie margin
    /// ([`Weights::with_tie_margin`]) both: the map those weights would
    /// give, from the head's input the workspace still holds.
    /// [`Error::BadTradeoff`] for a map head or either out of range.
    pub fn map_at_decision(&self, raster: &Raster, ws: &Workspace, at: Decision, out: &mut Eom) -> Result<(), Error> {
        let bad = Error::BadTradeoff {
            layer: arch::HEAD_LAYER as u8,
        };
        let valid = cdf_head::valid_tradeoff(at.tradeoff) && at.tie_margin.is_valid();
        if self.weights.head() != HeadKind::Distribution || !valid {
            return Err(bad);
        }
        let input = LAYERS.get(arch::HEAD_LAYER).map_or(NONE, |l| l.inputs[0]);
        self.cdf_head(raster, ws.output(input as usize), Some(at), out)
    }

    /// After [`Model::predict`] on `raster` with `ws`, each cell's
    /// distribution as the head's decision reads it
    /// ([`cdf_head::cell_distribution`]) into `out`, one per cell (zeros on
    /// the cells the raster shows occupied): with
    /// [`Model::map_from_distributions`], the maps of many decisions for the
    /// price of one head. [`Error::BadTradeoff`] for a map head,
    /// [`Error::Shape`] for an `out` not of one entry per cell.
    pub fn head_distributions(
        &self,
        raster: &Raster,
        ws: &Workspace,
        out: &mut [[i32; cdf_head::BINS]],
    ) -> Result<(), Error> {
        let record = self.weights.layer(arch::HEAD_LAYER).ok_or(Error::Shape)?;
        if self.weights.head() != HeadKind::Distribution {
            return Err(Error::BadTradeoff {
                layer: arch::HEAD_LAYER as u8,
            });
        }
        let layer = arch::head_layer(HeadKind::Distribution);
        let p = params::cdf_head(&layer, record, self.weights.activations());
        let input = ws.output(LAYERS.get(arch::HEAD_LAYER).map_or(NONE, |l| l.inputs[0]) as usize);
        let channels = p.in_channels.max(1);
        if out.len() != input.len() / channels {
            return Err(Error::Shape);
        }
        let prior = raster.plane(channel::PRIOR);
        for (cell, (c, pixel)) in out.iter_mut().zip(input.chunks_exact(channels)).enumerate() {
            *c = match raster.known_occupied(cell) {
                true => [0; cdf_head::BINS],
                false => cdf_head::cell_distribution(&p, pixel, prior.get(cell)).ok_or(Error::Shape)?,
            };
        }
        Ok(())
    }

    /// The map at `at` from the cells' distributions
    /// ([`Model::head_distributions`] of the same raster): what
    /// [`Model::map_at_decision`] gives, the floor applied if the weights
    /// have one.
    pub fn map_from_distributions(
        &self,
        raster: &Raster,
        distributions: &[[i32; cdf_head::BINS]],
        at: Decision,
        out: &mut Eom,
    ) -> Result<(), Error> {
        let valid = cdf_head::valid_tradeoff(at.tradeoff) && at.tie_margin.is_valid();
        if self.weights.head() != HeadKind::Distribution || !valid {
            return Err(Error::BadTradeoff {
                layer: arch::HEAD_LAYER as u8,
            });
        }
        if distributions.len() != out.cells().len() {
            return Err(Error::Shape);
        }
        for (cell, (o, c)) in out.cells_mut().iter_mut().zip(distributions).enumerate() {
            *o = match raster.known_occupied(cell) {
                true => U5F3::ZERO,
                false => cdf_head::decide_from(c, at.tradeoff, at.tie_margin),
            };
        }
        if let Some(at) = self.weights.floor() {
            let (prior, drivable) = (raster.plane(channel::PRIOR), raster.plane(channel::DRIVABLE));
            floor::apply(out.cells_mut(), prior, drivable, at);
        }
        Ok(())
    }

    /// The distributional head on `input` (at `at`, or as the weights
    /// say), only on the cells the raster does not already show occupied
    /// (the others are 0), then the physics floor if the weights have one
    /// ([`Weights::floor`]).
    fn cdf_head(&self, raster: &Raster, input: &[i16], at: Option<Decision>, out: &mut Eom) -> Result<(), Error> {
        let record = self.weights.layer(arch::HEAD_LAYER).ok_or(Error::Shape)?;
        let layer = arch::head_layer(HeadKind::Distribution);
        let mut p = params::cdf_head(&layer, record, self.weights.activations());
        if let Some(at) = at {
            (p.tradeoff, p.tie_margin) = (at.tradeoff, at.tie_margin);
        }
        let prior = raster.plane(channel::PRIOR);
        cdf_head::cdf_head_of_parsed_blob_where(&p, input, prior, out.cells_mut(), |cell| {
            !raster.known_occupied(cell)
        })?;
        if let Some(at) = self.weights.floor() {
            floor::apply(out.cells_mut(), prior, raster.plane(channel::DRIVABLE), at);
        }
        Ok(())
    }

    /// [`Model::predict`], calling `observe(layer, output)` after every layer
    /// with that layer's output (empty for the softmax, the head and the upsamplings), so
    /// that tools can compare each layer with the float model.
    pub fn predict_observed(
        &self,
        raster: &Raster,
        ws: &mut Workspace,
        out: &mut Eom,
        mut observe: impl FnMut(usize, &[i16]),
    ) -> Result<(), Error> {
        // The first layer reads the raster channels-last, like every other
        // layer its input: a copy in arena bytes free until then (`arch::RASTER_AT`).
        let copy = ws
            .arena
            .get_mut(RASTER_AT..RASTER_AT + RASTER_VALUES)
            .ok_or(Error::Shape)?;
        raster.write_channels_last(copy)?;
        let bits = self.weights.activations();
        for (index, layer) in LAYERS.iter().enumerate() {
            let record = self.weights.layer(index).ok_or(Error::Shape)?;
            let half_range = self.weights.sums_below_half_range(index);
            // An upsampling has no tensor: its reader reads its input (`arch::stored_input`).
            let [a, b] = [arch::stored_input(index, 0), arch::stored_input(index, 1)].map(|i| match i {
                NONE => (0, 0),
                INPUT => (RASTER_AT, RASTER_AT + RASTER_VALUES),
                i => range_of(i as usize),
            });
            let scratch_at = SCRATCH_AT.get(index).copied().unwrap_or(0);
            let scratch = (scratch_at, scratch_at + SCRATCH_VALUES.get(index).copied().unwrap_or(0));
            let over_first = OVERWRITES.get(index).is_some_and(|&over| over != NONE);
            let from = LAYERS.get(layer.inputs[0] as usize).map_or(layer.size, |l| l.size);
            if over_first {
                // The output takes its first input's place (`arch::OVERWRITES`).
                let [first, second, scratch] = carve(&mut ws.arena, [a, b, scratch])?;
                match layer.kind {
                    LayerKind::Conv => {
                        let p = conv::Conv {
                            input_layout: Layout::ChannelsLast,
                            ..params::conv(layer, record, bits)
                        };
                        let (held, kept) = scratch
                            .split_at_mut_checked(arch::held_row_values(index))
                            .ok_or(Error::Shape)?;
                        conv::conv2d_over_first_of_parsed_blob(&p, first, second, held, kept, half_range)?;
                    }
                    LayerKind::Add => add::add_over_first(&params::add(record, bits), first, second)?,
                    _ => return Err(Error::Shape),
                }
                observe(index, ws.output(index));
                continue;
            }
            let (output, a, b, scratch): (&mut [i16], &[i16], &[i16], &mut [i16]) = if scratch.0 == scratch.1 {
                let (output, [a, b]) = split(&mut ws.arena, range_of(index), [a, b])?;
                (output, a, b, &mut [])
            } else {
                let [output, a, b, scratch] = carve(&mut ws.arena, [range_of(index), a, b, scratch])?;
                (output, a, b, scratch)
            };
            match layer.kind {
                LayerKind::Conv => {
                    let parts = [a, b];
                    let parts = if layer.inputs[1] == NONE {
                        &parts[..1]
                    } else {
                        &parts[..]
                    };
                    let p = conv::Conv {
                        input_layout: Layout::ChannelsLast,
                        ..params::conv(layer, record, bits)
                    };
                    conv::conv2d_of_parsed_blob(&p, parts, output, scratch, half_range)?;
                }
                LayerKind::MaxPool => pool::max_pool_2x2(layer.in_channels, from, a, output)?,
                // Read through by the convolution after it (`conv::Conv::upsampled`).
                LayerKind::Upsample => {}
                LayerKind::Add => add::add(&params::add(record, bits), a, b, output)?,
                LayerKind::Softmax => attention::softmax(
                    &params::softmax(layer, record, bits),
                    a,
                    b,
                    &mut ws.logits,
                    &mut ws.attention,
                )?,
                LayerKind::Gate => attention::gate(&params::gate(record, bits), a, &ws.attention, output)?,
                LayerKind::Head => match self.weights.head() {
                    HeadKind::Map => {
                        head::head_of_parsed_blob(&params::head(layer, record, bits), a, out.cells_mut())?;
                        clear_known_occupied(raster, out);
                    }
                    HeadKind::Distribution => self.cdf_head(raster, a, None, out)?,
                },
            }
            observe(index, ws.output(index));
        }
        Ok(())
    }
}
