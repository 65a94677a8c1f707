//! The kernel's one error type: every way an input, a blob or an op's
//! parameters can be refused, each case distinct so callers can react.

/// Everything that can go wrong, each case distinct so callers can react.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Error {
    /// A coordinate, size or heading is NaN or infinite.
    NonFinite,
    /// A box with no area, a polygon with fewer than three corners or no area, a lane with no length.
    DegenerateShape,
    /// A list would exceed its compile-time capacity.
    Capacity,
    /// A track holds no step, or the ego lacks part of its history.
    ShortHistory,
    /// A tensor or parameter slice has the wrong length for the op.
    Shape,
    /// The blob ends before its header says it does.
    Truncated,
    /// The blob does not start with `EOMQ`.
    BadMagic,
    /// The blob's format version is not the one this kernel reads.
    UnsupportedVersion(u16),
    /// The blob has bytes past the length its header gives.
    TrailingBytes,
    /// The blob's CRC-32 does not match its contents.
    Checksum,
    /// The blob was made for another network architecture.
    ArchitectureMismatch,
    /// A layer record disagrees with the architecture spec or with itself
    /// (a section of the wrong length, a shape byte off the spec).
    BadLayer {
        /// Index of the layer in [`crate::arch::LAYERS`].
        layer: u8,
    },
    /// A zero point is outside the blob's activation width, or differs from
    /// the output zero point of the layer that feeds it.
    BadZeroPoint {
        /// Index of the layer in [`crate::arch::LAYERS`].
        layer: u8,
    },
    /// A requantization is outside TFLite's range: the multiplier neither 0
    /// nor in `[2^30, 2^31)`, or the shift outside `quant::MIN_SHIFT..=quant::MAX_SHIFT`
    /// (or, for an addition's inputs, a rescaling that could overflow the sum).
    BadRequantization {
        /// Index of the layer in [`crate::arch::LAYERS`].
        layer: u8,
    },
    /// A weight is outside the symmetric int8 range `[-127, 127]`.
    BadWeight {
        /// Index of the layer in [`crate::arch::LAYERS`].
        layer: u8,
    },
    /// A look-up table (the head's `U5F3` codes, the softmax's exponentials)
    /// holds a value outside its range.
    BadTable {
        /// Index of the layer in [`crate::arch::LAYERS`].
        layer: u8,
    },
    /// A decision parameter of the distributional head is out of range (the
    /// trade-off `λ` outside `1..=2^24`, a part of the tie margin outside
    /// `0..=2^24`, both `Q24`, or the floor past the horizon), or one was
    /// asked of a map head, which has none.
    BadTradeoff {
        /// Index of the layer in [`crate::arch::LAYERS`].
        layer: u8,
    },
    /// The worst-case accumulation of an output channel,
    /// `|bias| + Σ|w| · (2^(bits-1) + |z|)`, does not fit an `i32`: some input would
    /// wrap the accumulator, so the blob cannot be computed exactly.
    AccumulatorRange {
        /// Index of the layer in [`crate::arch::LAYERS`].
        layer: u8,
        /// The output channel.
        channel: u16,
    },
    /// An op's parameters could overflow its `i32` arithmetic on some input
    /// (the op-level twin of [`Error::AccumulatorRange`], for callers that
    /// build op parameters themselves).
    Overflow,
    /// The blob's activation width is not one of 8 to 16 bits.
    BadActivationBits(u16),
    /// An input activation of an op lies outside the width its parameters
    /// give ([`crate::ops::ActivationBits`]): the op's exact-arithmetic bound would
    /// not hold for it.
    ActivationRange,
}

impl core::fmt::Display for Error {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Error::NonFinite => f.write_str("a number is NaN or infinite"),
            Error::DegenerateShape => f.write_str("a shape has no length or no area"),
            Error::Capacity => f.write_str("a list is over its capacity"),
            Error::ShortHistory => f.write_str("a track has too little history"),
            Error::Shape => f.write_str("a tensor has the wrong shape"),
            Error::Truncated => f.write_str("the blob is truncated"),
            Error::BadMagic => f.write_str("not an eomap blob (bad magic)"),
            Error::UnsupportedVersion(v) => write!(f, "unsupported blob version {v}"),
            Error::TrailingBytes => f.write_str("the blob has trailing bytes"),
            Error::Checksum => f.write_str("the blob's checksum does not match (corrupted)"),
            Error::ArchitectureMismatch => f.write_str("the blob is for another architecture"),
            Error::BadLayer { layer } => write!(f, "layer {layer} of the blob is invalid"),
            Error::BadZeroPoint { layer } => write!(f, "layer {layer} of the blob has a zero point out of range"),
            Error::BadRequantization { layer } => {
                write!(f, "layer {layer} of the blob has a multiplier or shift out of range")
            }
            Error::BadWeight { layer } => write!(f, "layer {layer} of the blob has a weight outside [-127, 127]"),
            Error::BadTable { layer } => write!(f, "layer {layer} of the blob has a table entry out of range"),
            Error::BadTradeoff { layer } => write!(
                f,
                "layer {layer}: a decision parameter (trade-off, tie margin, floor) is out of range, or the head has none (a map head)"
            ),
            Error::AccumulatorRange { layer, channel } => write!(
                f,
                "layer {layer}, output channel {channel}: the worst-case accumulation does not fit 32 bits"
            ),
            Error::Overflow => f.write_str("the op's parameters could overflow its 32-bit arithmetic"),
            Error::BadActivationBits(bits) => {
                write!(f, "the blob's activations have {bits} bits; this kernel runs 8 to 16")
            }
            Error::ActivationRange => f.write_str("an input activation is outside the op's width"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for Error {}
