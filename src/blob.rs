//! The weights blob: one self-checking little-endian file per quantized model.
//!
//! ```text
//! offset  size           field
//! 0       4              magic "EOMQ"
//! 4       2              format version (VERSION)
//! 6       2              layer count (arch::LAYER_COUNT)
//! 8       4              total length in bytes, CRC included
//! 12      4              architecture hash (arch::ARCH_HASH)
//! 16      2              input channels
//! 18      2              activation bits, 8 to 16 (ops::ActivationBits)
//! 20      88 x layers    layer records, in arch::LAYERS order (below)
//! ...                    data sections, each 4-byte aligned
//! len-4   4              CRC-32 (IEEE) of every byte before it
//! ```
//!
//! A layer record:
//!
//! ```text
//! 0  u8 kind   1 u8 relu   2 u8 kernel   3 u8 dilation
//! 4  u16 in_channels   6 u16 out_channels   8 u16 size   10 u16 reserved (head: floor)
//! 12 i32 input zero point   16 i32 second input zero point   20 i32 output zero point
//! 24 3 x (i32 multiplier, i32 shift)   scalar requantizations (add: a, b, out;
//!                                       gate: out; softmax: logit gap to table index;
//!                                       distributional head: the first is its
//!                                       tie margin (δ, δ_s), the second its
//!                                       table format (code, 0), the third unused)
//! 48 f32 input scale   52 f32 output scale   (for tools only; inference never reads them)
//! 56 4 x (u32 offset, u32 length)      data sections: conv and head: weights
//!                                       (conv: [out][ky][kx][in] int8 values as
//!                                       i16 LE; head: int8), bias,
//!                                       per-channel (multiplier, shift); head: + U5F3 table;
//!                                       softmax: exp table
//! ```
//!
//! The head's "output zero point" is its table index of logit 0 (the
//! accumulator is requantized straight to an index of the table, which
//! holds a power of two of entries, never decreasing: 256 to 4096 for the
//! map head, 256 to 16384 for the distributional head).
//!
//! The head record says which head the blob holds ([`HeadKind`]): 1 output
//! channel for the map head, [`CDF_BINS`] for the distributional head
//! (version 5). The distributional head's sections are `[bin][in]` int8
//! weights, one bias and one `(multiplier, shift)` per bin, and a table of
//! `Q16` probabilities as little-endian `u16`s; its "second input zero
//! point" (it reads one input) holds the trade-off `λ` in `Q24`
//! ([`crate::ops::cdf_head`]). From version 6 its bias section may go on
//! past the biases with the prior offsets, `[T][bin]` `i32` in each bin's
//! accumulator units. Its "reserved" field is the physics floor
//! ([`crate::ops::floor`]): 0 for none, `1 + s` for a map never later than
//! the prior channel's step moved `s` earlier (`s` ≤ 30). Blobs written
//! before the floor have 0 there, so they read as before; a kernel from
//! before it refuses a floored blob as [`Error::BadLayer`] rather than
//! ignoring the floor.
//!
//! Zero points are of the activation width the header gives (the raster's
//! is 0 at any width: it is int8 at scale 1/127).
//!
//! [`Weights::parse`] checks all of it once and then only borrows: the int8
//! weights are read in place from the caller's bytes (flash on a
//! microcontroller). Each kind of damage has its own [`Error`]: a short file
//! is [`Error::Truncated`], a changed byte [`Error::Checksum`] (or, in the
//! first 12 bytes, [`Error::BadMagic`], [`Error::UnsupportedVersion`],
//! [`Error::Truncated`] / [`Error::TrailingBytes`] for the length field), an
//! intact blob of another network [`Error::ArchitectureMismatch`].

use crate::arch::{
    head_layer, layer_with_head, HeadKind, Layer, LayerKind, ARCH, ARCH_HASH, CDF_BINS, HEAD_LAYER, INPUT, LAYERS,
    LAYER_COUNT, NONE,
};
use crate::crc::crc32;
use crate::error::Error;
use crate::ops::{add::Add, attention, cdf_head, floor, head, ActivationBits};
use crate::quant::{first_overflowing_channel, WeightBytes};

/// The first four bytes of every blob.
pub const MAGIC: [u8; 4] = *b"EOMQ";
/// The format version this kernel reads and writes.
///
/// Version 2 stores convolution weights `[out][ky][kx][in]` (TFLite's OHWI),
/// the order the channels-last kernel reduces in, each int8 value as a
/// little-endian `i16` so that one 32-bit load is the two operands of one
/// `SMLAD` (and 16 of them one `vpmaddwd` operand) with no unpacking;
/// version 1 stored them `[out][in][ky][kx]`, one byte each.
///
/// Version 3 requantizes the head's accumulator straight to an index of a
/// table of up to 4096 entries (its record's output zero point is the index
/// of logit 0); version 2 went through an int8 logit into 256 entries (index
/// = logit code + 128).
///
/// Version 4 gives the activations' width in the header (bytes 18-19, 8 to
/// 12 bits then, 13 now; zero points and clamps follow it); versions 1 to 3
/// were int8. The format did not change for 13 bits, nor for the
/// distributional head's tables of more than 4096 entries: a kernel from
/// before either refuses such a blob ([`Error::BadActivationBits`],
/// [`Error::BadTable`]) rather than misreading it.
/// Otherwise versions 1 to 4 are identical, and `upgrade` (with the `std`
/// feature) converts any of them to version 4 at 8 bits, the same numbers.
///
/// Version 5 may hold the distributional head ([`HeadKind::Distribution`]);
/// a blob with the map head is written as version 4
/// ([`MAP_HEAD_VERSION`]), so firmware with a version-4 kernel still reads
/// every map-head blob, and refuses a distributional one by its version.
///
/// Version 6 may give the distributional head prior offsets
/// ([`crate::ops::cdf_head`]): its bias section then holds, after the
/// [`CDF_BINS`] biases, [`cdf_head::PRIOR_OFFSETS_BYTES`] of offsets. A
/// distributional head without them is written as version 5
/// ([`DISTRIBUTION_VERSION`]), byte for byte as before.
///
/// Version 7 may give the distributional head a tie margin `(δ, δ_s)`
/// ([`Weights::tie_margin`]) in its first scalar requantization's slot
/// (the head has no scalar requantization; before, the slot was `(0, 0)`).
/// A blob without a margin is written as before (5 or 6), so a
/// version-6 kernel reads it, and refuses one that leans by its version
/// rather than deciding without the lean.
///
/// Version 8 may give the distributional head a table of `Q24`
/// probabilities read with an interpolated index
/// ([`cdf_head::TableFormat::Q24Interpolated`], `u32` LE entries), its
/// format's code in the second scalar requantization's slot (0 before:
/// the `Q16` table). A blob with a `Q16` table is written as before.
pub const VERSION: u16 = 8;
/// The version a distributional head with a tie margin and a `Q16` table is written as.
pub const TIE_MARGIN_VERSION: u16 = 7;
/// The version a distributional head with prior offsets and no tie margin is written as.
pub const PRIOR_OFFSETS_VERSION: u16 = 6;
/// The version a distributional head without prior offsets is written as.
pub const DISTRIBUTION_VERSION: u16 = 5;
/// The version a blob with the map head is written as (and the oldest this kernel reads).
pub const MAP_HEAD_VERSION: u16 = 4;
/// Bytes of the header.
pub const HEADER_BYTES: usize = 20;
/// Bytes of one layer record.
pub const RECORD_BYTES: usize = 88;
/// Data sections per record.
pub const SECTIONS: usize = 4;
/// Zero point of the raster: its values are already int8 at scale 1/127 (at any activation width).
pub const RASTER_ZERO_POINT: i32 = 0;
/// Scale of the raster (127 = 1.0).
pub const RASTER_SCALE: f32 = 1.0 / 127.0;

fn u16_at(bytes: &[u8], at: usize) -> Option<u16> {
    match bytes.get(at..at + 2) {
        Some(&[a, b]) => Some(u16::from_le_bytes([a, b])),
        _ => None,
    }
}

fn u32_at(bytes: &[u8], at: usize) -> Option<u32> {
    match bytes.get(at..at + 4) {
        Some(&[a, b, c, d]) => Some(u32::from_le_bytes([a, b, c, d])),
        _ => None,
    }
}

fn i32_at(bytes: &[u8], at: usize) -> Option<i32> {
    u32_at(bytes, at).map(|v| v as i32)
}

/// Byte offsets of a layer record's fields (the table above): the parser
/// reads and the writer writes through these, so the two cannot drift.
pub mod field {
    /// `u8` layer kind.
    pub const KIND: usize = 0;
    /// `u8` 1 if a ReLU follows.
    pub const RELU: usize = 1;
    /// `u8` kernel size.
    pub const KERNEL: usize = 2;
    /// `u8` dilation.
    pub const DILATION: usize = 3;
    /// `u16` input channels.
    pub const IN_CHANNELS: usize = 4;
    /// `u16` output channels.
    pub const OUT_CHANNELS: usize = 6;
    /// `u16` output rows (= columns).
    pub const SIZE: usize = 8;
    /// `u16` reserved: 0, except the distributional head's floor code.
    pub const FLOOR: usize = 10;
    /// Bytes fixed by the architecture spec (the fields above and 2 reserved).
    pub const SPEC_BYTES: usize = 12;
    /// 2 x `i32`: the distributional head's tie margin `(δ, δ_s)` (`Q24`,
    /// version 7), where its first scalar requantization would be: it has none.
    pub const TIE_MARGIN: usize = REQUANT;
    /// `i32`: the distributional head's table format's code
    /// ([`crate::ops::cdf_head::TableFormat::code`], version 8), where its
    /// second scalar requantization's multiplier would be (its shift 0).
    pub const TABLE_FORMAT: usize = REQUANT + 8;
    /// `i32`: the distributional head's trade-off `λ` (`Q24`), where a
    /// second input's zero point would be: it reads one input.
    pub const TRADEOFF: usize = SECOND_ZERO_POINT;
    /// `i32` zero point of the (first) input.
    pub const INPUT_ZERO_POINT: usize = 12;
    /// `i32` zero point of the second input.
    pub const SECOND_ZERO_POINT: usize = 16;
    /// `i32` zero point of the output.
    pub const OUTPUT_ZERO_POINT: usize = 20;
    /// 3 x (`i32` multiplier, `i32` shift).
    pub const REQUANT: usize = 24;
    /// `f32` input scale.
    pub const INPUT_SCALE: usize = 48;
    /// `f32` output scale.
    pub const OUTPUT_SCALE: usize = 52;
    /// [`super::SECTIONS`] x (`u32` offset, `u32` length).
    pub const SECTIONS: usize = 56;
}

const _: () = assert!(field::SECTIONS + 8 * SECTIONS == RECORD_BYTES);
const _: () = assert!(
    section::WEIGHTS == 0
        && section::BIAS == 1
        && section::CHANNEL_REQUANT == 2
        && section::TABLE == 3
        && section::EXP_TABLE == 0
        && SECTIONS == 4
);

/// What each of a record's data sections holds, by layer kind: the one
/// table the parser, the model and the writer name them by.
pub mod section {
    /// Convolution and head: the int8 weights (a convolution's
    /// `[out][ky][kx][in]` as `i16` LE, a head's `[out][in]` one byte each).
    pub const WEIGHTS: usize = 0;
    /// Convolution and head: one `i32` bias per output channel. In the blob
    /// the distributional head's prior offsets follow them in this section;
    /// the parser hands them apart ([`super::Record::biases_and_prior_offsets`]).
    pub const BIAS: usize = 1;
    /// Convolution and head: one `(i32 multiplier, i32 shift)` per output channel.
    pub const CHANNEL_REQUANT: usize = 2;
    /// Head: its table (the map head's `U5F3` steps, the distributional
    /// head's probabilities: `Q16` as `u16` LE, or `Q24` as `u32` LE from
    /// version 8, [`crate::ops::cdf_head::TableFormat`]).
    pub const TABLE: usize = 3;
    /// Softmax: its table of exponentials (`u32` LE).
    pub const EXP_TABLE: usize = 0;
}

/// One layer's quantization parameters as the format lays them out: a
/// layer record with its data sections, borrowed from a parsed blob
/// ([`LayerRecord`]) or owned by the writer (`LayerParams`, with `std`). One
/// type, so a field added to the format is added once. Its slots are the
/// format's; what a slot means for a kind of layer is read through that
/// kind's typed view ([`LayerRecord::conv`], [`LayerRecord::cdf_head`], ...)
/// and written through the named setters below, never by position.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Record<S> {
    /// Zero point of the (first) input.
    pub input_zero_point: i32,
    /// Zero point of the second input (add, softmax), else equal to the first.
    pub second_zero_point: i32,
    /// Zero point of the output.
    pub output_zero_point: i32,
    /// Scalar requantizations, `(multiplier, shift)`.
    pub requant: [(i32, i32); 3],
    /// Input scale, for tools.
    pub input_scale: f32,
    /// Output scale, for tools.
    pub output_scale: f32,
    /// Data sections (empty when unused), named by [`section`].
    pub sections: [S; SECTIONS],
    /// The distributional head's floor code ([`Weights::floor`]); 0 elsewhere.
    pub floor: u16,
}

/// A layer record borrowed from a parsed blob.
pub type LayerRecord<'a> = Record<&'a [u8]>;

impl<S> Record<S> {
    /// A distributional head's trade-off `λ`, `Q24` ([`field::TRADEOFF`]).
    pub fn tradeoff(&self) -> i32 {
        self.second_zero_point
    }

    /// Sets a distributional head's trade-off ([`field::TRADEOFF`]).
    pub fn set_tradeoff(&mut self, lambda: i32) {
        self.second_zero_point = lambda;
    }

    /// A distributional head's tie margin ([`field::TIE_MARGIN`]).
    pub fn tie_margin(&self) -> cdf_head::TieMargin {
        let (base, per_step) = self.requant[0];
        cdf_head::TieMargin { base, per_step }
    }

    /// Sets a distributional head's tie margin ([`field::TIE_MARGIN`]).
    pub fn set_tie_margin(&mut self, margin: cdf_head::TieMargin) {
        self.requant[0] = (margin.base, margin.per_step);
    }

    /// A distributional head's table format ([`field::TABLE_FORMAT`]);
    /// `None` for a code no kernel writes or a slot's shift other than 0.
    pub fn table_format(&self) -> Option<cdf_head::TableFormat> {
        match self.requant[1] {
            (code, 0) => cdf_head::TableFormat::from_code(code),
            _ => None,
        }
    }

    /// Sets a distributional head's table format ([`field::TABLE_FORMAT`]).
    pub fn set_table_format(&mut self, format: cdf_head::TableFormat) {
        self.requant[1] = (format.code(), 0);
    }
}

impl<S: AsRef<[u8]>> Record<S> {
    /// A distributional head's biases and its prior offsets, which follow
    /// them in [`section::BIAS`] (empty: none).
    pub fn biases_and_prior_offsets(&self) -> (&[u8], &[u8]) {
        split_biases(self.sections[section::BIAS].as_ref())
    }

    /// Whether a distributional head has prior offsets ([`cdf_head::PRIOR_OFFSETS_BYTES`]).
    pub fn has_prior_offsets(&self) -> bool {
        self.sections[section::BIAS].as_ref().len() > 4 * CDF_BINS
    }
}

impl<S> Record<S> {
    /// An addition's parameters: the record's zero points and its three
    /// scalar requantizations (a, b, out), as the format lays them out, at
    /// the blob's activation width.
    pub fn add(&self, activations: ActivationBits) -> Add {
        Add {
            activations,
            a_zero_point: self.input_zero_point,
            b_zero_point: self.second_zero_point,
            out_zero_point: self.output_zero_point,
            a_requant: self.requant[0],
            b_requant: self.requant[1],
            out_requant: self.requant[2],
        }
    }
}

/// A distributional head's bias section: its biases, and the prior offsets
/// after them (empty: none). Without a panic path (`get`, not `split_at`).
fn split_biases(bias: &[u8]) -> (&[u8], &[u8]) {
    let at = bias.len().min(4 * CDF_BINS);
    (bias.get(..at).unwrap_or_default(), bias.get(at..).unwrap_or_default())
}

/// A convolution's record, named ([`LayerRecord::conv`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConvRecord<'a> {
    /// Zero point of the input (of both, concatenated).
    pub input_zero_point: i32,
    /// Zero point of the output.
    pub output_zero_point: i32,
    /// [`section::WEIGHTS`].
    pub weights: &'a [u8],
    /// [`section::BIAS`].
    pub bias: &'a [u8],
    /// [`section::CHANNEL_REQUANT`].
    pub requant: &'a [u8],
}

/// The map head's record, named ([`LayerRecord::head`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeadRecord<'a> {
    /// Zero point of the input.
    pub input_zero_point: i32,
    /// The table index of logit 0 (the record's output zero point slot).
    pub index_zero_point: i32,
    /// [`section::WEIGHTS`].
    pub weights: &'a [u8],
    /// [`section::BIAS`].
    pub bias: &'a [u8],
    /// [`section::CHANNEL_REQUANT`].
    pub requant: &'a [u8],
    /// [`section::TABLE`]: `U5F3` steps.
    pub table: &'a [u8],
}

/// The distributional head's record, named ([`LayerRecord::cdf_head`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CdfHeadRecord<'a> {
    /// The weights, biases, requantizations and table, as the map head's
    /// (the table of probabilities, stored as `table_format` says).
    pub head: HeadRecord<'a>,
    /// How the table is stored and read (the parser has checked the code).
    pub table_format: cdf_head::TableFormat,
    /// The prior offsets (empty: none).
    pub prior_offsets: &'a [u8],
    /// The trade-off `λ`, `Q24`.
    pub tradeoff: i32,
    /// The tie margin.
    pub tie_margin: cdf_head::TieMargin,
    /// The physics floor's code ([`floor::floor_of`]).
    pub floor: u16,
}

/// The attention softmax's record, named ([`LayerRecord::softmax`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SoftmaxRecord<'a> {
    /// Zero point of the keys.
    pub key_zero_point: i32,
    /// Zero point of the queries.
    pub query_zero_point: i32,
    /// Logit gap to table index (the first scalar requantization).
    pub index_requant: (i32, i32),
    /// [`section::EXP_TABLE`].
    pub table: &'a [u8],
}

/// The attention gate's record, named ([`LayerRecord::gate`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GateRecord {
    /// Zero point of the input.
    pub input_zero_point: i32,
    /// Zero point of the output.
    pub output_zero_point: i32,
    /// Product to output (the first scalar requantization).
    pub requant: (i32, i32),
}

impl<'a> LayerRecord<'a> {
    /// This record read as a convolution's.
    pub fn conv(&self) -> ConvRecord<'a> {
        ConvRecord {
            input_zero_point: self.input_zero_point,
            output_zero_point: self.output_zero_point,
            weights: self.sections[section::WEIGHTS],
            bias: self.sections[section::BIAS],
            requant: self.sections[section::CHANNEL_REQUANT],
        }
    }

    /// This record read as the map head's.
    pub fn head(&self) -> HeadRecord<'a> {
        HeadRecord {
            input_zero_point: self.input_zero_point,
            index_zero_point: self.output_zero_point,
            weights: self.sections[section::WEIGHTS],
            bias: self.sections[section::BIAS],
            requant: self.sections[section::CHANNEL_REQUANT],
            table: self.sections[section::TABLE],
        }
    }

    /// This record read as the distributional head's.
    pub fn cdf_head(&self) -> CdfHeadRecord<'a> {
        let (biases, prior_offsets) = split_biases(self.sections[section::BIAS]);
        CdfHeadRecord {
            head: HeadRecord {
                bias: biases,
                ..self.head()
            },
            prior_offsets,
            table_format: self.table_format().unwrap_or_default(),
            tradeoff: self.tradeoff(),
            tie_margin: self.tie_margin(),
            floor: self.floor,
        }
    }

    /// This record read as the softmax's.
    pub fn softmax(&self) -> SoftmaxRecord<'a> {
        SoftmaxRecord {
            key_zero_point: self.input_zero_point,
            query_zero_point: self.second_zero_point,
            index_requant: self.requant[0],
            table: self.sections[section::EXP_TABLE],
        }
    }

    /// This record read as the gate's.
    pub fn gate(&self) -> GateRecord {
        GateRecord {
            input_zero_point: self.input_zero_point,
            output_zero_point: self.output_zero_point,
            requant: self.requant[0],
        }
    }
}

// One bit per layer in `Weights::half_range`.
const _: () = assert!(LAYER_COUNT <= 32);

/// A parsed, checked blob. Borrows the bytes; copies nothing.
#[derive(Clone, Copy, Debug)]
pub struct Weights<'a> {
    records: [LayerRecord<'a>; LAYER_COUNT],
    activations: ActivationBits,
    head: HeadKind,
    /// Bit `i`: every channel of convolution `i` accumulates below `2^30`
    /// ([`Weights::sums_below_half_range`]).
    half_range: u32,
}

impl<'a> Weights<'a> {
    /// Checks a blob (framing, checksum, architecture, every record) and borrows it.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, Error> {
        let (body, version) = frame(bytes, MAP_HEAD_VERSION..=VERSION)?;
        let bits = u16_at(body, 18).ok_or(Error::Truncated)?;
        let activations = u8::try_from(bits)
            .ok()
            .and_then(ActivationBits::new)
            .ok_or(Error::BadActivationBits(bits))?;
        let body_end = body.len();
        let data_start = HEADER_BYTES + RECORD_BYTES * LAYER_COUNT;
        if data_start > body_end {
            return Err(Error::BadLayer { layer: 0 });
        }

        // The head record says which head; one that is neither is off the spec of a map head.
        let head = head_kind_of(body).unwrap_or(HeadKind::Map);
        if let Some(layer) = first_record_off_spec(body, head) {
            return Err(Error::BadLayer { layer: layer as u8 });
        }
        if head == HeadKind::Distribution && version < DISTRIBUTION_VERSION {
            return Err(Error::BadLayer {
                layer: HEAD_LAYER as u8,
            });
        }
        let mut records = [LayerRecord::default(); LAYER_COUNT];
        for (index, slot) in records.iter_mut().enumerate() {
            let bad = Error::BadLayer { layer: index as u8 };
            let at = HEADER_BYTES + index * RECORD_BYTES;
            let raw = body.get(at..at + RECORD_BYTES).ok_or(bad)?;
            *slot = read_record(raw, body, data_start).ok_or(bad)?;
        }
        for (index, record) in records.iter().enumerate() {
            check_record(index, record, &records, activations, head)?;
        }
        // Prior offsets came with version 6, the tie margin with 7, the
        // interpolated table with 8: an older blob that has them is damaged.
        let newer = records.get(HEAD_LAYER).is_some_and(|r| {
            (version < PRIOR_OFFSETS_VERSION && r.has_prior_offsets())
                || (version < TIE_MARGIN_VERSION && r.tie_margin() != cdf_head::TieMargin::NONE)
                || (version < VERSION
                    && head == HeadKind::Distribution
                    && r.table_format() != Some(cdf_head::TableFormat::Q16))
        });
        if newer {
            return Err(Error::BadLayer {
                layer: HEAD_LAYER as u8,
            });
        }
        // Which convolutions accumulate below 2^30 (the Cortex-M7's shorter
        // requantization), decided once here rather than on every call.
        let half_range = LAYERS
            .iter()
            .zip(&records)
            .enumerate()
            .fold(0u32, |mask, (index, (layer, r))| {
                let conv = r.conv();
                let below = layer.kind == LayerKind::Conv
                    && crate::quant::largest_accumulation_bound(
                        conv.weights,
                        WeightBytes::I16,
                        layer.in_channels * layer.kernel * layer.kernel,
                        conv.bias,
                        conv.input_zero_point,
                        activations,
                    ) < crate::quant::HALF_RANGE;
                mask | u32::from(below).checked_shl(index as u32).unwrap_or(0)
            });
        Ok(Self {
            records,
            activations,
            head,
            half_range,
        })
    }

    /// Whether every output channel of layer `index`, a convolution, has an
    /// accumulation bound below `2^30` ([`crate::quant::accumulation_bound`]):
    /// then twice any of its accumulations fits an `i32`, which the
    /// Cortex-M7's shorter requantization needs
    /// ([`crate::ops::mac::Pair::with_sums_below_half_range`]). False for
    /// every other layer.
    pub fn sums_below_half_range(&self, index: usize) -> bool {
        index < 32 && self.half_range & (1 << index) != 0
    }

    /// Which head the network has.
    pub fn head(&self) -> HeadKind {
        self.head
    }

    /// The distributional head's trade-off `λ` in `Q24`
    /// ([`crate::ops::cdf_head`]); `None` for the map head.
    pub fn tradeoff(&self) -> Option<i32> {
        match self.head {
            HeadKind::Map => None,
            HeadKind::Distribution => self.records.get(HEAD_LAYER).map(Record::tradeoff),
        }
    }

    /// The same weights at another trade-off `λ` (`Q24`, see
    /// [`cdf_head::tradeoff_q24`]): the one blob serves every operating
    /// point, and firmware can move along the curve at run time.
    /// [`Error::BadTradeoff`] for a `λ` out of `1..=2^24` or a map head,
    /// which has no trade-off (its operating point is in its table).
    pub fn with_tradeoff(mut self, lambda: i32) -> Result<Self, Error> {
        let bad = Error::BadTradeoff {
            layer: HEAD_LAYER as u8,
        };
        if self.head != HeadKind::Distribution || !cdf_head::valid_tradeoff(lambda) {
            return Err(bad);
        }
        let head = self.records.get_mut(HEAD_LAYER).ok_or(bad)?;
        head.set_tradeoff(lambda);
        Ok(self)
    }

    /// The distributional head's tie margin ([`crate::ops::cdf_head`]: the
    /// map is the earliest step whose cost is within the margin of the
    /// lowest); `None` for the map head, [`cdf_head::TieMargin::NONE`] in
    /// blobs before version 7.
    pub fn tie_margin(&self) -> Option<cdf_head::TieMargin> {
        match self.head {
            HeadKind::Map => None,
            HeadKind::Distribution => self.records.get(HEAD_LAYER).map(Record::tie_margin),
        }
    }

    /// The same weights at another tie margin (see
    /// [`cdf_head::TieMargin::from_real`]), like [`Weights::with_tradeoff`]
    /// a decision parameter firmware may change at run time.
    /// [`Error::BadTradeoff`] for a part out of `0..=2^24` or a map head.
    pub fn with_tie_margin(mut self, margin: cdf_head::TieMargin) -> Result<Self, Error> {
        let bad = Error::BadTradeoff {
            layer: HEAD_LAYER as u8,
        };
        if self.head != HeadKind::Distribution || !margin.is_valid() {
            return Err(bad);
        }
        let head = self.records.get_mut(HEAD_LAYER).ok_or(bad)?;
        head.set_tie_margin(margin);
        Ok(self)
    }

    /// The physics floor ([`crate::ops::floor`]): the steps the prior is
    /// moved earlier and the cells it is dilated by, or `None` for no floor (and
    /// for the map head).
    pub fn floor(&self) -> Option<floor::Floor> {
        match self.head {
            HeadKind::Map => None,
            HeadKind::Distribution => self.records.get(HEAD_LAYER).and_then(|r| floor::floor_of(r.floor)),
        }
    }

    /// The same weights with the physics floor `floor` (`None`: no floor),
    /// like [`Weights::with_tradeoff`] a decision parameter firmware may
    /// change at run time. [`Error::BadTradeoff`] for a map head or more
    /// than [`floor::MAX_STEPS`] steps.
    pub fn with_floor(mut self, floor: Option<floor::Floor>) -> Result<Self, Error> {
        let bad = Error::BadTradeoff {
            layer: HEAD_LAYER as u8,
        };
        let code = floor::code_of(floor).ok_or(bad)?;
        if self.head != HeadKind::Distribution {
            return Err(bad);
        }
        let head = self.records.get_mut(HEAD_LAYER).ok_or(bad)?;
        head.floor = code;
        Ok(self)
    }

    /// Whether the distributional head has prior offsets ([`crate::ops::cdf_head`]).
    pub fn prior_offsets(&self) -> bool {
        self.head == HeadKind::Distribution && self.records.get(HEAD_LAYER).is_some_and(Record::has_prior_offsets)
    }

    /// The width of every activation of the network.
    pub fn activations(&self) -> ActivationBits {
        self.activations
    }

    /// The parameters of layer `index` (of [`LAYERS`]).
    pub fn layer(&self, index: usize) -> Option<&LayerRecord<'a>> {
        self.records.get(index)
    }

    /// All layer records, in [`LAYERS`] order.
    pub fn layers(&self) -> &[LayerRecord<'a>; LAYER_COUNT] {
        &self.records
    }
}

/// The framing of a blob of a format in `versions`, checked in the order a reader
/// meets it (magic, version, length, CRC, architecture): the bytes before
/// the CRC, and the version.
fn frame(bytes: &[u8], versions: core::ops::RangeInclusive<u16>) -> Result<(&[u8], u16), Error> {
    if bytes.len() < HEADER_BYTES {
        return Err(Error::Truncated);
    }
    if bytes.get(0..4) != Some(&MAGIC[..]) {
        return Err(Error::BadMagic);
    }
    let found = u16_at(bytes, 4).ok_or(Error::Truncated)?;
    if !versions.contains(&found) {
        return Err(Error::UnsupportedVersion(found));
    }
    let total = u32_at(bytes, 8).ok_or(Error::Truncated)? as usize;
    if bytes.len() < total || total < HEADER_BYTES + 4 {
        return Err(Error::Truncated);
    }
    if bytes.len() > total {
        return Err(Error::TrailingBytes);
    }
    let body_end = total - 4;
    let stored_crc = u32_at(bytes, body_end).ok_or(Error::Truncated)?;
    let body = bytes.get(..body_end).ok_or(Error::Truncated)?;
    if crc32(body.iter().copied()) != stored_crc {
        return Err(Error::Checksum);
    }
    let layer_count = u16_at(bytes, 6).unwrap_or(0) as usize;
    let hash = u32_at(bytes, 12).unwrap_or(0);
    let input_channels = u16_at(bytes, 16).unwrap_or(0) as usize;
    if hash != ARCH_HASH || layer_count != LAYER_COUNT || input_channels != ARCH.input_channels {
        return Err(Error::ArchitectureMismatch);
    }
    Ok((body, found))
}

fn read_record<'a>(raw: &[u8], body: &'a [u8], data_start: usize) -> Option<LayerRecord<'a>> {
    let mut sections: [&'a [u8]; SECTIONS] = [&[]; SECTIONS];
    for (s, section) in sections.iter_mut().enumerate() {
        let offset = u32_at(raw, field::SECTIONS + 8 * s)? as usize;
        let len = u32_at(raw, field::SECTIONS + 8 * s + 4)? as usize;
        if len > 0 {
            let end = offset.checked_add(len)?;
            if offset < data_start {
                return None;
            }
            *section = body.get(offset..end)?;
        }
    }
    let requant = |i: usize| {
        let at = field::REQUANT + 8 * i;
        Some((i32_at(raw, at)?, i32_at(raw, at + 4)?))
    };
    Some(LayerRecord {
        input_zero_point: i32_at(raw, field::INPUT_ZERO_POINT)?,
        second_zero_point: i32_at(raw, field::SECOND_ZERO_POINT)?,
        output_zero_point: i32_at(raw, field::OUTPUT_ZERO_POINT)?,
        requant: [requant(0)?, requant(1)?, requant(2)?],
        input_scale: f32::from_bits(u32_at(raw, field::INPUT_SCALE)?),
        output_scale: f32::from_bits(u32_at(raw, field::OUTPUT_SCALE)?),
        sections,
        floor: u16_at(raw, field::FLOOR)?,
    })
}

fn valid_requant((multiplier, shift): (i32, i32)) -> bool {
    crate::quant::valid_multiplier(multiplier, shift)
}

fn per_channel_requant_ok(bytes: &[u8]) -> bool {
    bytes
        .chunks_exact(8)
        .all(|pair| valid_requant((i32_at(pair, 0).unwrap_or(-1), i32_at(pair, 4).unwrap_or(0))))
}

/// Output zero point of whatever feeds input slot `input` of a layer.
fn source_zero_point(input: u8, records: &[LayerRecord<'_>]) -> Option<i32> {
    match input {
        NONE => None,
        INPUT => Some(RASTER_ZERO_POINT),
        i => records.get(i as usize).map(|r| r.output_zero_point),
    }
}

/// Record `index` agrees with the spec and with the records that feed it,
/// and every value in it computes exactly: each kind of violation its own
/// [`Error`], naming the layer.
fn check_record(
    index: usize,
    r: &LayerRecord<'_>,
    records: &[LayerRecord<'_>],
    activations: ActivationBits,
    head: HeadKind,
) -> Result<(), Error> {
    if index >= LAYER_COUNT {
        return Err(Error::BadLayer { layer: index as u8 });
    }
    let layer = &layer_with_head(index, head);
    let at = index as u8;
    // The distributional head reads one input; its second zero point's slot is its trade-off.
    let tradeoff = layer.kind == LayerKind::Head && head == HeadKind::Distribution;
    let bad = Error::BadLayer { layer: at };
    let require = |ok: bool, error: Error| if ok { Ok(()) } else { Err(error) };

    // Zero points: of the activation width, and equal to the output zero point of what feeds them.
    let valid_zero_point = |zp: i32| activations.holds(zp);
    let first = source_zero_point(layer.inputs[0], records);
    let second = source_zero_point(layer.inputs[1], records);
    // The head's output "zero point" is a table index, checked with its table below.
    let output_zp_ok = layer.kind == LayerKind::Head || valid_zero_point(r.output_zero_point);
    let zps_ok = valid_zero_point(r.input_zero_point)
        && (tradeoff || valid_zero_point(r.second_zero_point))
        && output_zp_ok
        && first == Some(r.input_zero_point)
        && second.is_none_or(|zp| zp == r.second_zero_point);
    require(zps_ok, Error::BadZeroPoint { layer: at })?;
    // The distributional head's first scalar slot is its tie margin, its
    // second its table format, both checked with its table below.
    let scalars = r.requant.iter().skip(2 * usize::from(tradeoff));
    require(
        scalars.copied().all(valid_requant),
        Error::BadRequantization { layer: at },
    )?;
    require(
        r.input_scale.is_finite() && r.output_scale.is_finite() && r.input_scale >= 0.0 && r.output_scale >= 0.0,
        bad,
    )?;

    // In the order of [`section`] (a const assertion holds it).
    let [s0, s1, s2, s3] = r.sections;
    let (out, inp, k) = (layer.out_channels, layer.in_channels, layer.kernel);
    match layer.kind {
        LayerKind::Conv => {
            require(
                s0.len() == 2 * out * inp * k * k && s1.len() == 4 * out && s2.len() == 8 * out && s3.is_empty(),
                bad,
            )?;
            // Concatenated inputs share one zero point (and scale).
            require(
                second.is_none_or(|zp| zp == r.input_zero_point),
                Error::BadZeroPoint { layer: at },
            )?;
            // Weights are int8 values (TFLite's symmetric [-127, 127]) stored as i16.
            let weights_ok = s0.chunks_exact(2).all(|w| match w {
                &[a, b] => (-127..=127).contains(&i16::from_le_bytes([a, b])),
                _ => false,
            });
            require(weights_ok, Error::BadWeight { layer: at })?;
            require(per_channel_requant_ok(s2), Error::BadRequantization { layer: at })?;
            if let Some(channel) =
                first_overflowing_channel(s0, WeightBytes::I16, inp * k * k, s1, r.input_zero_point, activations)
            {
                return Err(Error::AccumulatorRange {
                    layer: at,
                    channel: channel as u16,
                });
            }
        }
        LayerKind::MaxPool | LayerKind::Upsample => {
            require(r.sections.iter().all(|s| s.is_empty()), bad)?;
            require(
                r.output_zero_point == r.input_zero_point,
                Error::BadZeroPoint { layer: at },
            )?;
        }
        LayerKind::Gate => require(r.sections.iter().all(|s| s.is_empty()), bad)?,
        LayerKind::Add => {
            require(r.sections.iter().all(|s| s.is_empty()), bad)?;
            // Both rescaled inputs together must fit the i32 sum.
            require(r.add(activations).fits(), Error::BadRequantization { layer: at })?;
        }
        LayerKind::Softmax => {
            let entries = s0.len() / 4;
            require(
                s0.len() % 4 == 0
                    && (1..=attention::MAX_TABLE_LEN).contains(&entries)
                    && s1.is_empty()
                    && s2.is_empty()
                    && s3.is_empty(),
                bad,
            )?;
            let table_ok = u32_at(s0, 0) == Some(attention::TABLE_ONE)
                && s0
                    .chunks_exact(4)
                    .all(|e| u32_at(e, 0).is_some_and(|v| v <= attention::TABLE_ONE));
            require(table_ok, Error::BadTable { layer: at })?;
        }
        LayerKind::Head => {
            // The distributional head's bias section may go on with the prior offsets.
            let offsets = match head {
                HeadKind::Distribution => cdf_head::PRIOR_OFFSETS_BYTES,
                HeadKind::Map => 0,
            };
            let bias_ok = s1.len() == 4 * out || (offsets > 0 && s1.len() == 4 * out + offsets);
            require(s0.len() == out * inp && bias_ok && s2.len() == 8 * out, bad)?;
            let s1 = s1.get(..4 * out).unwrap_or(&[]);
            require(s0.iter().all(|&w| w as i8 != i8::MIN), Error::BadWeight { layer: at })?;
            require(per_channel_requant_ok(s2), Error::BadRequantization { layer: at })?;
            let entries = match head {
                HeadKind::Map => {
                    require(head::valid_table(s3), Error::BadTable { layer: at })?;
                    s3.len()
                }
                HeadKind::Distribution => {
                    let format = r.table_format().ok_or(Error::BadTable { layer: at })?;
                    require(cdf_head::valid_table(s3, format), Error::BadTable { layer: at })?;
                    require(
                        cdf_head::valid_tradeoff(r.tradeoff())
                            && floor::valid_code(r.floor)
                            && r.tie_margin().is_valid(),
                        Error::BadTradeoff { layer: at },
                    )?;
                    s3.len() / format.entry_bytes()
                }
            };
            require(
                (0..entries as i64).contains(&(r.output_zero_point as i64)),
                Error::BadZeroPoint { layer: at },
            )?;
            if let Some(channel) =
                first_overflowing_channel(s0, WeightBytes::I8, inp, s1, r.input_zero_point, activations)
            {
                return Err(Error::AccumulatorRange {
                    layer: at,
                    channel: channel as u16,
                });
            }
        }
    }
    Ok(())
}

// The attention's logits and the softmax sum fit their integers for the
// spec's shapes (the ops check the same bounds for any caller).
const _: () = assert!(LAYERS[crate::arch::SOFTMAX_LAYER].in_channels <= attention::MAX_CHANNELS);
const _: () = assert!(crate::arch::ATTENTION_POSITIONS <= 1 << 15);

/// The record bytes the spec dictates for layer `index` of a network with a `head` head.
fn spec_header(index: usize, head: HeadKind) -> [u8; field::SPEC_BYTES] {
    let mut h = [0u8; field::SPEC_BYTES];
    let layer: Option<Layer> = (index < LAYER_COUNT).then(|| layer_with_head(index, head));
    if let Some(l) = layer {
        h[field::KIND] = l.kind as u8;
        h[field::RELU] = l.relu as u8;
        h[field::KERNEL] = l.kernel as u8;
        h[field::DILATION] = l.dilation as u8;
        for (at, value) in [
            (field::IN_CHANNELS, l.in_channels),
            (field::OUT_CHANNELS, l.out_channels),
            (field::SIZE, l.size),
        ] {
            h[at..at + 2].copy_from_slice(&(value as u16).to_le_bytes());
        }
    }
    h
}

/// Whether record `index`'s spec bytes are the spec's for a `head` head:
/// all of them, but the distributional head's floor code (checked with the
/// record, [`check_record`]).
fn on_spec(found: &[u8], index: usize, head: HeadKind) -> bool {
    let spec = spec_header(index, head);
    let free = index == HEAD_LAYER && head == HeadKind::Distribution;
    let upto = if free { field::FLOOR } else { field::SPEC_BYTES };
    found.get(..upto) == spec.get(..upto) && found.len() == field::SPEC_BYTES
}

/// The first record whose kind and shape bytes differ from the spec's.
fn first_record_off_spec(body: &[u8], head: HeadKind) -> Option<usize> {
    (0..LAYER_COUNT).find(|&i| {
        let at = HEADER_BYTES + i * RECORD_BYTES;
        !body
            .get(at..at + field::SPEC_BYTES)
            .is_some_and(|found| on_spec(found, i, head))
    })
}

/// The head whose spec bytes the head record holds, if either.
fn head_kind_of(body: &[u8]) -> Option<HeadKind> {
    let at = HEADER_BYTES + HEAD_LAYER * RECORD_BYTES;
    let found = body.get(at..at + field::SPEC_BYTES)?;
    [HeadKind::Map, HeadKind::Distribution]
        .into_iter()
        .find(|&h| on_spec(found, HEAD_LAYER, h))
}

// The two heads differ in their spec bytes (the output channels), so a record says which it is.
const _: () = assert!(head_layer(HeadKind::Map).out_channels != head_layer(HeadKind::Distribution).out_channels);
const _: () = assert!(CDF_BINS == cdf_head::BINS);

#[cfg(feature = "std")]
pub use writer::{conv_weight_section, encode, encode_for, head_of, ohwi_from_oihw, upgrade, LayerParams};

/// The writer: host side, beside the parser so one module owns the format.
#[cfg(feature = "std")]
mod writer {
    use super::*;
    use std::vec::Vec;

    /// Convolution weights `[out][in][ky][kx]` (PyTorch's and candle's order)
    /// rearranged to the blob's `[out][ky][kx][in]`.
    pub fn ohwi_from_oihw<T: Copy>(weights: &[T], out_channels: usize, in_channels: usize, kernel: usize) -> Vec<T> {
        let taps = kernel * kernel;
        let mut ohwi = Vec::with_capacity(weights.len());
        for co in 0..out_channels {
            for tap in 0..taps {
                for ci in 0..in_channels {
                    if let Some(&w) = weights.get((co * in_channels + ci) * taps + tap) {
                        ohwi.push(w);
                    }
                }
            }
        }
        ohwi
    }

    /// Convolution weights `[out][in][ky][kx]` int8 (as the quantizer makes
    /// them) as the blob's section: `[out][ky][kx][in]`, each an `i16` LE.
    pub fn conv_weight_section(weights: &[i8], out_channels: usize, in_channels: usize, kernel: usize) -> Vec<u8> {
        ohwi_from_oihw(weights, out_channels, in_channels, kernel)
            .into_iter()
            .flat_map(|w| (w as i16).to_le_bytes())
            .collect()
    }

    /// An older blob rewritten as the current version, the same numbers so
    /// the same maps: from version 1 the conv weights are rearranged to
    /// `[out][ky][kx][in]` and widened; from versions 1 and 2 the head's int8
    /// logit zero point `z` becomes the index of logit 0 in its 256-entry
    /// table, `z + 128`; versions 1 to 3 were int8, so the result says 8
    /// activation bits. Checks the old blob's framing and checksum first.
    pub fn upgrade(bytes: &[u8]) -> Result<Vec<u8>, Error> {
        let version = match bytes.get(4..6) {
            Some(&[a, b]) => u16::from_le_bytes([a, b]),
            _ => return Err(Error::Truncated),
        };
        if !(1..MAP_HEAD_VERSION).contains(&version) {
            return Err(Error::UnsupportedVersion(version));
        }
        let (body, _) = frame(bytes, version..=version)?;
        let data_start = HEADER_BYTES + RECORD_BYTES * LAYER_COUNT;
        let mut layers = Vec::with_capacity(LAYER_COUNT);
        for (index, layer) in LAYERS.iter().enumerate() {
            let bad = Error::BadLayer { layer: index as u8 };
            let raw = body.get(HEADER_BYTES + index * RECORD_BYTES..).ok_or(bad)?;
            let r = read_record(raw, body, data_start).ok_or(bad)?;
            let mut params = LayerParams::from_record(&r);
            if layer.kind == LayerKind::Conv && version == 1 {
                if r.sections[section::WEIGHTS].len() != layer.weight_count() {
                    return Err(bad);
                }
                let oihw: Vec<i8> = r.sections[section::WEIGHTS].iter().map(|&b| b as i8).collect();
                params.sections[section::WEIGHTS] =
                    conv_weight_section(&oihw, layer.out_channels, layer.in_channels, layer.kernel);
            }
            if layer.kind == LayerKind::Head && version <= 2 {
                params.output_zero_point = r.output_zero_point.saturating_add(128);
            }
            layers.push(params);
        }
        let out = encode(&layers, ActivationBits::INT8);
        // The result must be a blob this kernel accepts.
        Weights::parse(&out)?;
        Ok(out)
    }

    /// One layer's quantized parameters, owned, ready to encode.
    pub type LayerParams = Record<Vec<u8>>;

    impl LayerParams {
        /// Gives a distributional head prior offsets (`[T][bin]` `i32` LE,
        /// [`cdf_head::PRIOR_OFFSETS_BYTES`]; empty: none), after its biases.
        pub fn set_prior_offsets(&mut self, offsets: &[u8]) {
            let bias = &mut self.sections[section::BIAS];
            bias.truncate(4 * CDF_BINS);
            bias.extend_from_slice(offsets);
        }

        /// The parameters a parsed record holds, owned (to re-encode or edit a blob).
        pub fn from_record(r: &LayerRecord<'_>) -> Self {
            Record {
                input_zero_point: r.input_zero_point,
                second_zero_point: r.second_zero_point,
                output_zero_point: r.output_zero_point,
                requant: r.requant,
                input_scale: r.input_scale,
                output_scale: r.output_scale,
                sections: r.sections.map(|s| s.to_vec()),
                floor: r.floor,
            }
        }
    }

    /// The head `layers` hold: distributional when the head has a bias per bin.
    pub fn head_of(layers: &[LayerParams]) -> HeadKind {
        match layers.get(HEAD_LAYER) {
            Some(h) if h.sections[section::BIAS].len() >= 4 * CDF_BINS => HeadKind::Distribution,
            _ => HeadKind::Map,
        }
    }

    /// Encodes a blob for the shipped architecture, its activations
    /// `activations` wide, with the head [`head_of`] finds: a map head as
    /// [`MAP_HEAD_VERSION`], a distributional one as [`DISTRIBUTION_VERSION`],
    /// as [`PRIOR_OFFSETS_VERSION`] when it has prior offsets, or as
    /// [`TIE_MARGIN_VERSION`] when it has a tie margin, as [`VERSION`]
    /// when its table is interpolated: the oldest version that holds it.
    pub fn encode(layers: &[LayerParams], activations: ActivationBits) -> Vec<u8> {
        let head = layers.get(HEAD_LAYER);
        let q16 = Some(cdf_head::TableFormat::Q16);
        let version = match head_of(layers) {
            HeadKind::Map => MAP_HEAD_VERSION,
            HeadKind::Distribution if head.is_some_and(|h| h.table_format() != q16) => VERSION,
            HeadKind::Distribution if head.is_some_and(|h| h.tie_margin() != cdf_head::TieMargin::NONE) => {
                TIE_MARGIN_VERSION
            }
            HeadKind::Distribution if head.is_some_and(Record::has_prior_offsets) => PRIOR_OFFSETS_VERSION,
            HeadKind::Distribution => DISTRIBUTION_VERSION,
        };
        encode_for(layers, version, ARCH_HASH, activations.bits() as u16)
    }

    /// Encodes a blob with an explicit version, architecture hash and
    /// activation bits (tests of refusals; versions before 4 had 0 there).
    pub fn encode_for(layers: &[LayerParams], version: u16, arch_hash: u32, activation_bits: u16) -> Vec<u8> {
        let data_start = HEADER_BYTES + RECORD_BYTES * layers.len();
        let mut data = Vec::new();
        let mut records = Vec::with_capacity(RECORD_BYTES * layers.len());
        for (index, layer) in layers.iter().enumerate() {
            let mut rec = [0u8; RECORD_BYTES];
            let mut put = |at: usize, bytes: [u8; 4]| rec[at..at + 4].copy_from_slice(&bytes);
            put(field::INPUT_ZERO_POINT, layer.input_zero_point.to_le_bytes());
            put(field::SECOND_ZERO_POINT, layer.second_zero_point.to_le_bytes());
            put(field::OUTPUT_ZERO_POINT, layer.output_zero_point.to_le_bytes());
            for (i, (m, s)) in layer.requant.iter().enumerate() {
                put(field::REQUANT + 8 * i, m.to_le_bytes());
                put(field::REQUANT + 8 * i + 4, s.to_le_bytes());
            }
            put(field::INPUT_SCALE, layer.input_scale.to_bits().to_le_bytes());
            put(field::OUTPUT_SCALE, layer.output_scale.to_bits().to_le_bytes());
            for (s, section) in layer.sections.iter().enumerate() {
                while data.len() % 4 != 0 {
                    data.push(0);
                }
                let offset = if section.is_empty() { 0 } else { data_start + data.len() };
                put(field::SECTIONS + 8 * s, (offset as u32).to_le_bytes());
                put(field::SECTIONS + 8 * s + 4, (section.len() as u32).to_le_bytes());
                data.extend_from_slice(section);
            }
            rec[..field::SPEC_BYTES].copy_from_slice(&spec_header(index, head_of(layers)));
            rec[field::FLOOR..field::FLOOR + 2].copy_from_slice(&layer.floor.to_le_bytes());
            records.extend_from_slice(&rec);
        }
        let total = data_start + data.len() + 4;
        let mut out = Vec::with_capacity(total);
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&version.to_le_bytes());
        out.extend_from_slice(&(layers.len() as u16).to_le_bytes());
        out.extend_from_slice(&(total as u32).to_le_bytes());
        out.extend_from_slice(&arch_hash.to_le_bytes());
        out.extend_from_slice(&(ARCH.input_channels as u16).to_le_bytes());
        out.extend_from_slice(&activation_bits.to_le_bytes());
        out.extend_from_slice(&records);
        out.extend_from_slice(&data);
        let crc = crc32(out.iter().copied());
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }
}

/// Test fixtures (feature `testing`): blobs for tests, benchmarks, fuzzing
/// and firmware bring-up. Not part of the kernel a product links.
#[cfg(feature = "testing")]
pub mod testing {
    use super::*;
    use std::vec::Vec;

    /// A valid blob with random weights and 12-bit activations, as the
    /// shipped model (deterministic per `seed`): for tests, benchmarks and
    /// firmware bring-up before trained weights exist.
    pub fn random_blob(seed: u64) -> Vec<u8> {
        random_blob_with(seed, ActivationBits::INT12)
    }

    /// [`random_blob`] at another activation width.
    ///
    /// Scales are chosen so that activations stay in range: ReLU outputs use
    /// the lowest value as zero point, K, Q and the head logit zero point 0.
    pub fn random_blob_with(seed: u64, activations: ActivationBits) -> Vec<u8> {
        encode(&random_layers(seed, activations), activations)
    }

    /// The layer parameters [`random_blob_with`] encodes. The same weights
    /// at every width; the biases and requantizations follow the width, so
    /// that the activations span about the same share of it.
    pub fn random_layers(seed: u64, activations: ActivationBits) -> Vec<LayerParams> {
        random_layers_with_head(seed, activations, HeadKind::Map)
    }

    /// [`random_blob_with`] with a `head` head: the distributional one
    /// has random weights per bin, a 1024-entry table of `Q16` sigmoids and
    /// `λ = 0.004`.
    pub fn random_blob_with_head(seed: u64, activations: ActivationBits, head: HeadKind) -> Vec<u8> {
        encode(&random_layers_with_head(seed, activations, head), activations)
    }

    /// The layer parameters [`random_blob_with_head`] encodes; the body is
    /// that of [`random_layers`] for the same seed.
    pub fn random_layers_with_head(seed: u64, activations: ActivationBits, head: HeadKind) -> Vec<LayerParams> {
        use crate::quant::quantize_multiplier;
        // Activations 2^(bits - 8) times larger than int8's.
        let wider = (1u32 << (activations.bits() - 8)) as f64;
        let lowest = activations.min();
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut zp_out = [0i32; LAYER_COUNT];
        let zp_of = |input: u8, zp_out: &[i32; LAYER_COUNT]| match input {
            INPUT => RASTER_ZERO_POINT,
            NONE => 0,
            i => zp_out[i as usize],
        };
        let mut layers = Vec::new();
        for (index, l) in LAYERS.iter().enumerate() {
            let zin = zp_of(l.inputs[0], &zp_out);
            let z2 = if l.inputs[1] == NONE {
                zin
            } else {
                zp_of(l.inputs[1], &zp_out)
            };
            let mut p = LayerParams {
                input_zero_point: zin,
                second_zero_point: z2,
                input_scale: 0.05,
                output_scale: 0.05,
                ..LayerParams::default()
            };
            let fan_in = (l.in_channels * l.kernel * l.kernel).max(1) as f64;
            let per_channel = |p: &mut LayerParams, next: &mut dyn FnMut() -> u64, out: usize, count: usize| {
                // Int8 values in [-127, 127] (one byte each; the caller widens conv weights).
                p.sections[section::WEIGHTS] = (0..count).map(|_| ((next() % 255) as i32 - 127) as i8 as u8).collect();
                p.sections[section::BIAS] = (0..out)
                    .flat_map(|_| ((((next() % 2001) as i32 - 1000) as f64 * wider) as i32).to_le_bytes())
                    .collect();
                let (m, s) = quantize_multiplier(1.0 / (fan_in.sqrt() * 60.0 * (1.0 + (next() % 100) as f64 / 100.0)));
                p.sections[section::CHANNEL_REQUANT] = (0..out)
                    .flat_map(|_| [m.to_le_bytes(), s.to_le_bytes()].concat())
                    .collect();
            };
            match l.kind {
                LayerKind::Conv => {
                    p.output_zero_point = if l.relu { lowest } else { 0 };
                    per_channel(&mut p, &mut next, l.out_channels, l.weight_count());
                    let values: Vec<i8> = p.sections[section::WEIGHTS].iter().map(|&b| b as i8).collect();
                    p.sections[section::WEIGHTS] = values.iter().flat_map(|&w| (w as i16).to_le_bytes()).collect();
                }
                LayerKind::MaxPool | LayerKind::Upsample => p.output_zero_point = zin,
                LayerKind::Add => {
                    p.output_zero_point = lowest;
                    // int8: (x − z) · 2^20 · 0.5 / 2^19; wider inputs have fewer headroom bits.
                    let headroom = (1u64 << Add::left_shift(activations)) as f64;
                    p.requant = [
                        quantize_multiplier(0.5),
                        quantize_multiplier(0.5),
                        quantize_multiplier(2.0 / headroom),
                    ];
                }
                LayerKind::Softmax => {
                    let shifted = (1u32 << attention::logit_shift(activations)) as f64;
                    p.requant[0] = quantize_multiplier(0.01 * 64.0 * shifted / (wider * wider));
                    p.sections[section::EXP_TABLE] = attention::exp_table(1.0 / 64.0, 1024)
                        .iter()
                        .flat_map(|e| e.to_le_bytes())
                        .collect();
                }
                LayerKind::Gate => {
                    p.output_zero_point = lowest;
                    let shifted = (1u32 << attention::gate_shift(activations)) as f64;
                    p.requant[0] = quantize_multiplier(shifted / (1u32 << 16) as f64);
                }
                LayerKind::Head if head == HeadKind::Distribution => {
                    let bins = CDF_BINS;
                    per_channel(&mut p, &mut next, bins, bins * l.in_channels);
                    // Logits rising with the bin, about 0.3 per bin (as a distribution function's).
                    p.sections[section::BIAS] = (0..bins as i32)
                        .flat_map(|j| {
                            ((((j - 15) * 20_000 + (next() % 2001) as i32 - 1000) as f64 * wider) as i32).to_le_bytes()
                        })
                        .collect();
                    let (m, s) = quantize_multiplier(4.0 / (fan_in.sqrt() * 60.0 * wider));
                    p.sections[section::CHANNEL_REQUANT] = (0..bins)
                        .flat_map(|_| [m.to_le_bytes(), s.to_le_bytes()].concat())
                        .collect();
                    p.output_zero_point = 512;
                    p.set_tradeoff(cdf_head::tradeoff_q24(0.004).unwrap_or(1));
                    p.sections[section::TABLE] = (0..1024)
                        .flat_map(|i| {
                            let x = (i as f64 - 512.0) * 0.01;
                            let q = (65536.0 / (1.0 + (-x).exp())).floor().min(65535.0) as u16;
                            q.to_le_bytes()
                        })
                        .collect();
                }
                LayerKind::Head => {
                    per_channel(&mut p, &mut next, 1, l.in_channels);
                    // A 1024-entry table, its index at a quarter of the step an int8 logit would have.
                    let (m, s) = quantize_multiplier(4.0 / (fan_in.sqrt() * 60.0 * wider));
                    p.sections[section::CHANNEL_REQUANT] = [m.to_le_bytes(), s.to_le_bytes()].concat();
                    p.output_zero_point = 512;
                    p.sections[section::TABLE] = (0..1024)
                        .map(|i| {
                            let x = (i as f64 - 512.0) * 0.01;
                            let t = crate::geometry::T as f64 / (1.0 + (-x).exp());
                            (8.0 * t).floor().clamp(0.0, head::MAX_BITS as f64) as u8
                        })
                        .collect();
                }
            }
            zp_out[index] = p.output_zero_point;
            layers.push(p);
        }
        layers
    }
}
