//! The blob parser refuses every kind of damage with its own error.

use eomap::blob::{
    self, encode_for, testing::random_blob, Weights, HEADER_BYTES, MAP_HEAD_VERSION, RECORD_BYTES, VERSION,
};
use eomap::ops::ActivationBits;
use eomap::{arch, quant, Error};

/// The width [`random_blob`] has.
const BITS: ActivationBits = ActivationBits::INT12;

#[test]
fn a_random_blob_parses() {
    let bytes = random_blob(7);
    let weights = Weights::parse(&bytes).expect("valid");
    assert_eq!(weights.layers().len(), arch::LAYER_COUNT);
    // Zero-copy: the conv weights are a view into the caller's bytes.
    let w = weights.layer(0).unwrap().sections[0];
    let range = bytes.as_ptr_range();
    assert!(range.contains(&w.as_ptr()));
}

#[test]
fn every_truncation_is_refused() {
    let bytes = random_blob(1);
    for len in 0..bytes.len() {
        let err = Weights::parse(&bytes[..len]).unwrap_err();
        assert!(matches!(err, Error::Truncated), "len {len}: {err:?}");
    }
    let mut longer = bytes.clone();
    longer.push(0);
    assert_eq!(Weights::parse(&longer).unwrap_err(), Error::TrailingBytes);
}

#[test]
fn every_flipped_byte_is_refused() {
    let bytes = random_blob(2);
    for at in 0..bytes.len() {
        let mut bad = bytes.clone();
        bad[at] ^= 0x20;
        let err = Weights::parse(&bad).unwrap_err();
        let expected_ok = match at {
            0..=3 => err == Error::BadMagic,
            4..=5 => matches!(err, Error::UnsupportedVersion(_)),
            8..=11 => matches!(err, Error::Truncated | Error::TrailingBytes),
            _ => err == Error::Checksum,
        };
        assert!(expected_ok, "byte {at}: {err:?}");
    }
}

#[test]
fn wrong_version_and_architecture_have_their_own_errors() {
    // Re-encode the records of a valid blob with another version and hash.
    let bytes = random_blob(3);
    let weights = Weights::parse(&bytes).unwrap();
    let layers: Vec<blob::LayerParams> = weights.layers().iter().map(blob::LayerParams::from_record).collect();
    assert_eq!(
        encode_for(&layers, MAP_HEAD_VERSION, arch::ARCH_HASH, 12),
        bytes,
        "the writer round-trips"
    );
    assert_eq!(
        Weights::parse(&encode_for(&layers, VERSION + 1, arch::ARCH_HASH, 12)).unwrap_err(),
        Error::UnsupportedVersion(VERSION + 1)
    );
    assert_eq!(
        Weights::parse(&encode_for(&layers, MAP_HEAD_VERSION, arch::ARCH_HASH ^ 1, 12)).unwrap_err(),
        Error::ArchitectureMismatch
    );
    // Activation widths outside 8..=16 bits.
    for bits in [0, 7, 17, 32, 0x0c00] {
        assert_eq!(
            Weights::parse(&encode_for(&layers, MAP_HEAD_VERSION, arch::ARCH_HASH, bits)).unwrap_err(),
            Error::BadActivationBits(bits)
        );
    }
    // The same records at 8 bits: the 12-bit zero points (ReLU outputs at -2048) no longer fit.
    assert!(matches!(
        Weights::parse(&blob::encode(&layers, ActivationBits::INT8)).unwrap_err(),
        Error::BadZeroPoint { .. }
    ));

    // A record that breaks a rule of the format, with a valid checksum, names
    // its layer and the kind of damage.
    let refused = |edit: &dyn Fn(&mut Vec<blob::LayerParams>)| {
        let mut bad = layers.clone();
        edit(&mut bad);
        Weights::parse(&blob::encode(&bad, BITS)).unwrap_err()
    };
    assert_eq!(refused(&|b| b[3].sections[0].truncate(1)), Error::BadLayer { layer: 3 });
    // A max-pool must keep its input's zero point.
    assert_eq!(
        refused(&|b| b[2].output_zero_point += 1),
        Error::BadZeroPoint { layer: 2 }
    );
    assert_eq!(
        refused(&|b| b[5].output_zero_point = 2048),
        Error::BadZeroPoint { layer: 5 }
    );
    // Shifts and multipliers in TFLite's range only.
    assert_eq!(
        refused(&|b| b[0].sections[2][4] = 99),
        Error::BadRequantization { layer: 0 }
    );
    assert_eq!(
        refused(&|b| b[1].sections[2][..4].copy_from_slice(&5i32.to_le_bytes())),
        Error::BadRequantization { layer: 1 }
    );
    assert_eq!(
        refused(&|b| b[24].requant[2].1 = -32),
        Error::BadRequantization { layer: 24 }
    );
    // An addition whose rescaled inputs could overflow their i32 sum.
    let add = arch::LAYERS
        .iter()
        .position(|l| l.kind == arch::LayerKind::Add)
        .unwrap();
    assert_eq!(
        refused(&|b| b[add].requant[0] = (i32::MAX, 12)),
        Error::BadRequantization { layer: add as u8 }
    );
    // Weights outside the symmetric int8 range.
    assert_eq!(
        refused(&|b| b[4].sections[0][..2].copy_from_slice(&128i16.to_le_bytes())),
        Error::BadWeight { layer: 4 }
    );
    assert_eq!(
        refused(&|b| b[24].sections[0][0] = 0x80),
        Error::BadWeight { layer: 24 }
    );
    // Tables: U5F3 past T, an exponential table not starting at one.
    assert_eq!(refused(&|b| b[24].sections[3][0] = 250), Error::BadTable { layer: 24 });
    let softmax = arch::SOFTMAX_LAYER;
    assert_eq!(
        refused(&|b| b[softmax].sections[0][0] ^= 1),
        Error::BadTable { layer: softmax as u8 }
    );
    // A bias that leaves no headroom: some input would wrap the accumulator.
    assert_eq!(
        refused(&|b| b[6].sections[1][12..16].copy_from_slice(&(i32::MAX - 1000).to_le_bytes())),
        Error::AccumulatorRange { layer: 6, channel: 3 }
    );
    assert_eq!(
        refused(&|b| b[24].sections[1].copy_from_slice(&i32::MIN.to_le_bytes())),
        Error::AccumulatorRange { layer: 24, channel: 0 }
    );
}

/// The accumulation bound is exact at its edge: a bias that leaves exactly
/// the headroom the weights need parses, one more does not.
#[test]
fn the_accumulation_bound_is_tight() {
    let bytes = random_blob(11);
    let weights = Weights::parse(&bytes).unwrap();
    let mut layers: Vec<blob::LayerParams> = weights.layers().iter().map(blob::LayerParams::from_record).collect();
    let (index, layer) = (7, arch::LAYERS[7]);
    assert_eq!(layer.kind, arch::LayerKind::Conv);
    let depth = layer.in_channels * layer.kernel * layer.kernel;
    let row = &layers[index].sections[0][..2 * depth];
    let abs_sum: i64 = row
        .chunks_exact(2)
        .map(|w| (i16::from_le_bytes([w[0], w[1]]) as i64).abs())
        .sum();
    let headroom = abs_sum * (BITS.magnitude() as i64 + (layers[index].input_zero_point as i64).abs());
    let edge = (i32::MAX as i64 - headroom) as i32;
    layers[index].sections[1][..4].copy_from_slice(&edge.to_le_bytes());
    assert!(Weights::parse(&blob::encode(&layers, BITS)).is_ok());
    layers[index].sections[1][..4].copy_from_slice(&(edge + 1).to_le_bytes());
    assert_eq!(
        Weights::parse(&blob::encode(&layers, BITS)).unwrap_err(),
        Error::AccumulatorRange {
            layer: index as u8,
            channel: 0
        }
    );
    // Half of it: below 2^30 the layer is marked for the Cortex-M7's
    // shorter requantization, at 2^30 it parses but is not.
    let half_edge = ((1i64 << 30) - 1 - headroom) as i32;
    layers[index].sections[1][..4].copy_from_slice(&half_edge.to_le_bytes());
    let below = blob::encode(&layers, BITS);
    let parsed = Weights::parse(&below).unwrap();
    let others_below = parsed.sums_below_half_range(index);
    layers[index].sections[1][..4].copy_from_slice(&(half_edge + 1).to_le_bytes());
    let at = blob::encode(&layers, BITS);
    let parsed_at = Weights::parse(&at).unwrap();
    assert!(!parsed_at.sums_below_half_range(index));
    // Channel 0 decided it where the other channels are below too.
    let rest_below = quant::largest_accumulation_bound(
        &layers[index].sections[0][2 * depth..],
        quant::WeightBytes::I16,
        depth,
        &layers[index].sections[1][4..],
        layers[index].input_zero_point,
        BITS,
    ) < quant::HALF_RANGE;
    assert_eq!(others_below, rest_below);
}

#[test]
fn the_shipped_blob_marks_every_convolution_and_nothing_else_below_half_range() {
    let weights = Weights::parse(eomap::BUNDLED_BLOB).unwrap();
    for (index, layer) in arch::LAYERS.iter().enumerate() {
        assert_eq!(
            weights.sums_below_half_range(index),
            layer.kind == arch::LayerKind::Conv,
            "{}",
            layer.name
        );
    }
    assert!(!weights.sums_below_half_range(arch::LAYERS.len()));
    assert!(!weights.sums_below_half_range(99));
}

/// The fields of header and records sit where the format's table (the
/// `blob` module docs, `DESIGN.md`) says, byte for byte: values planted in
/// the writer's parameters are read back at the documented offsets, written
/// here as the table's numbers.
#[test]
fn fields_sit_at_the_documented_offsets() {
    let weights_bytes = random_blob(4);
    let weights = Weights::parse(&weights_bytes).unwrap();
    let mut layers: Vec<blob::LayerParams> = weights.layers().iter().map(blob::LayerParams::from_record).collect();
    let index = 3;
    let p = &mut layers[index];
    p.second_zero_point = -77;
    p.requant[1] = (0x4A0B_0C0D, -5);
    p.output_scale = 1.5;
    let bytes = blob::encode(&layers, BITS);
    let at = |offset: usize, len: usize| &bytes[offset..offset + len];
    assert_eq!(at(0, 4), b"EOMQ");
    assert_eq!(at(4, 2), &MAP_HEAD_VERSION.to_le_bytes());
    assert_eq!(at(6, 2), &(arch::LAYER_COUNT as u16).to_le_bytes());
    assert_eq!(at(8, 4), &(bytes.len() as u32).to_le_bytes());
    assert_eq!(at(12, 4), &arch::ARCH_HASH.to_le_bytes());
    assert_eq!(at(18, 2), &12u16.to_le_bytes());
    let record = 20 + 88 * index;
    let layer = &arch::LAYERS[index];
    assert_eq!(at(record, 1), &[layer.kind as u8]);
    assert_eq!(at(record + 6, 2), &(layer.out_channels as u16).to_le_bytes());
    assert_eq!(at(record + 16, 4), &(-77i32).to_le_bytes());
    assert_eq!(at(record + 24 + 8, 4), &0x4A0B_0C0Di32.to_le_bytes());
    assert_eq!(at(record + 24 + 12, 4), &(-5i32).to_le_bytes());
    assert_eq!(at(record + 52, 4), &1.5f32.to_bits().to_le_bytes());
    // The first data section of layer 0 starts right after the records, 4-byte aligned.
    let first_section = u32::from_le_bytes(at(20 + 56, 4).try_into().unwrap()) as usize;
    assert_eq!(first_section, 20 + 88 * arch::LAYER_COUNT);
    assert_eq!((HEADER_BYTES, RECORD_BYTES), (20, 88));
}

/// Older blobs made from a current int8 one by the inverse changes, written
/// here by index, not by the code under test: version 3 (no activation
/// width in the header: int8), version 2 (also the head's int8 logit zero
/// point `z` where version 3 has the index `z + 128` of a 256-entry table)
/// and version 1 (also conv weights `[out][in][ky][kx]`, one byte each).
/// `upgrade` gives the current bytes back from all three, and refuses what
/// is not an intact old blob.
#[test]
fn older_blobs_upgrade_to_the_same_numbers() {
    let mut current_layers = blob::testing::random_layers(5, ActivationBits::INT8);
    let head = arch::LAYERS
        .iter()
        .position(|l| l.kind == arch::LayerKind::Head)
        .unwrap();
    // Version 2 could hold only a 256-entry table.
    current_layers[head].sections[3] = (0..256).map(|i| (i * 240 / 255) as u8).collect();
    current_layers[head].output_zero_point = 128 + 17;
    let bytes = blob::encode(&current_layers, ActivationBits::INT8);
    Weights::parse(&bytes).unwrap();
    let v3 = encode_for(&current_layers, 3, arch::ARCH_HASH, 0);

    let mut v2_layers = current_layers.clone();
    v2_layers[head].output_zero_point = 17;
    let v1_layers: Vec<blob::LayerParams> = v2_layers
        .iter()
        .zip(arch::LAYERS.iter())
        .map(|(p, l)| {
            let mut p = p.clone();
            if l.kind == arch::LayerKind::Conv {
                let (o, i, k) = (l.out_channels, l.in_channels, l.kernel);
                let ohwi = &p.sections[0];
                let mut oihw = vec![0u8; ohwi.len() / 2];
                for co in 0..o {
                    for ci in 0..i {
                        for ky in 0..k {
                            for kx in 0..k {
                                let at = 2 * (((co * k + ky) * k + kx) * i + ci);
                                let w = i16::from_le_bytes([ohwi[at], ohwi[at + 1]]);
                                oihw[((co * i + ci) * k + ky) * k + kx] = i8::try_from(w).unwrap() as u8;
                            }
                        }
                    }
                }
                p.sections[0] = oihw;
            }
            p
        })
        .collect();
    let v2 = encode_for(&v2_layers, 2, arch::ARCH_HASH, 0);
    let v1 = encode_for(&v1_layers, 1, arch::ARCH_HASH, 0);
    assert_ne!(v1[20..], bytes[20..], "the weights moved");
    for (old, version) in [(&v1, 1), (&v2, 2), (&v3, 3)] {
        assert_eq!(Weights::parse(old).unwrap_err(), Error::UnsupportedVersion(version));
        assert_eq!(blob::upgrade(old).unwrap(), bytes, "version {version}");
    }

    assert_eq!(
        blob::upgrade(&bytes).unwrap_err(),
        Error::UnsupportedVersion(MAP_HEAD_VERSION)
    );
    assert_eq!(blob::upgrade(&v1[..v1.len() - 1]).unwrap_err(), Error::Truncated);
    let mut flipped = v1.clone();
    flipped[HEADER_BYTES + 7] ^= 1;
    assert_eq!(blob::upgrade(&flipped).unwrap_err(), Error::Checksum);
    assert_eq!(
        blob::upgrade(&encode_for(&v1_layers, 1, arch::ARCH_HASH ^ 1, 0)).unwrap_err(),
        Error::ArchitectureMismatch
    );
}

/// A blob with the distributional head: version 5 (6 with prior offsets),
/// its head known, and each kind of damage to that head its own error.
#[test]
fn a_distributional_head_parses_and_its_damage_is_named() {
    use eomap::blob::testing::random_layers_with_head;
    use eomap::blob::DISTRIBUTION_VERSION;
    use eomap::ops::cdf_head;
    let head = arch::HEAD_LAYER;
    let layers = random_layers_with_head(5, BITS, arch::HeadKind::Distribution);
    let bytes = blob::encode(&layers, BITS);
    assert_eq!(bytes[4..6], DISTRIBUTION_VERSION.to_le_bytes());
    // Prior offsets after the biases: version 6, and a version-5 blob with them is damaged.
    let mut with_offsets = layers.clone();
    with_offsets[head].sections[1]
        .extend((0..cdf_head::PRIOR_OFFSETS_BYTES / 4).flat_map(|i| (i as i32 - 400).to_le_bytes()));
    let offset_bytes = blob::encode(&with_offsets, BITS);
    assert_eq!(offset_bytes[4..6], blob::PRIOR_OFFSETS_VERSION.to_le_bytes());
    assert!(Weights::parse(&offset_bytes).unwrap().prior_offsets());
    assert!(!Weights::parse(&bytes).unwrap().prior_offsets());
    assert_eq!(
        Weights::parse(&encode_for(&with_offsets, DISTRIBUTION_VERSION, arch::ARCH_HASH, 12)).unwrap_err(),
        Error::BadLayer { layer: head as u8 }
    );
    let mut short = with_offsets.clone();
    short[head].sections[1].truncate(4 * cdf_head::BINS + 8);
    assert_eq!(
        Weights::parse(&blob::encode(&short, BITS)).unwrap_err(),
        Error::BadLayer { layer: head as u8 }
    );
    let weights = Weights::parse(&bytes).unwrap();
    assert_eq!(weights.head(), arch::HeadKind::Distribution);
    assert_eq!(weights.tradeoff(), cdf_head::tradeoff_q24(0.004));
    // Version 4 has no distributional head; version 5 holds a map head too.
    assert_eq!(
        Weights::parse(&encode_for(&layers, MAP_HEAD_VERSION, arch::ARCH_HASH, 12)).unwrap_err(),
        Error::BadLayer { layer: head as u8 }
    );
    // A record off the spec before the head is named first, even when the head's is off too.
    let mut off_spec = bytes.clone();
    off_spec[HEADER_BYTES + 3 * RECORD_BYTES + blob::field::KERNEL] = 5;
    off_spec[HEADER_BYTES + head * RECORD_BYTES + blob::field::OUT_CHANNELS] = 7;
    let body_end = off_spec.len() - 4;
    let crc = eomap::crc::crc32(off_spec[..body_end].iter().copied());
    off_spec[body_end..].copy_from_slice(&crc.to_le_bytes());
    assert_eq!(Weights::parse(&off_spec).unwrap_err(), Error::BadLayer { layer: 3 });
    let map = blob::testing::random_layers(5, BITS);
    let map_v5 = encode_for(&map, VERSION, arch::ARCH_HASH, 12);
    assert_eq!(Weights::parse(&map_v5).unwrap().head(), arch::HeadKind::Map);

    let refused = |edit: &dyn Fn(&mut blob::LayerParams)| {
        let mut bad = layers.clone();
        edit(&mut bad[head]);
        Weights::parse(&blob::encode(&bad, BITS)).unwrap_err()
    };
    let at = head as u8;
    assert_eq!(refused(&|h| h.set_tradeoff(0)), Error::BadTradeoff { layer: at });
    assert_eq!(
        refused(&|h| h.set_tradeoff(cdf_head::MAX_TRADEOFF + 1)),
        Error::BadTradeoff { layer: at }
    );
    // The physics floor: a code past the horizon is refused; one in range
    // reads back, plain (1 + s) or dilated by d cells (1 + 31 d + s).
    assert_eq!(refused(&|h| h.floor = 94), Error::BadTradeoff { layer: at });
    assert_eq!(refused(&|h| h.floor = u16::MAX), Error::BadTradeoff { layer: at });
    let mut floored = layers.clone();
    floored[head].floor = 4;
    let floor_of = |l: &[_]| Weights::parse(&blob::encode(l, BITS)).unwrap().floor();
    assert_eq!(floor_of(&floored), Some(eomap::ops::floor::Floor::plain(3)));
    floored[head].floor = 31;
    assert_eq!(floor_of(&floored), Some(eomap::ops::floor::Floor::plain(30)));
    floored[head].floor = 32;
    assert_eq!(floor_of(&floored), Some(eomap::ops::floor::Floor::dilated(0, 1)));
    floored[head].floor = 93;
    assert_eq!(floor_of(&floored), Some(eomap::ops::floor::Floor::dilated(30, 2)));
    assert_eq!(weights.floor(), None);
    // Only the distributional head's record has a floor: anywhere else the field is off the spec.
    let mut other = layers.clone();
    other[3].floor = 1;
    assert_eq!(
        Weights::parse(&blob::encode(&other, BITS)).unwrap_err(),
        Error::BadLayer { layer: 3 }
    );
    let mut map_floored = map.clone();
    map_floored[head].floor = 1;
    assert_eq!(
        Weights::parse(&blob::encode(&map_floored, BITS)).unwrap_err(),
        Error::BadLayer { layer: at }
    );
    assert_eq!(refused(&|h| h.sections[3].swap(3, 1001)), Error::BadTable { layer: at });
    assert_eq!(
        refused(&|h| h.sections[3].truncate(1000)),
        Error::BadTable { layer: at }
    );
    assert_eq!(
        refused(&|h| h.output_zero_point = 1024),
        Error::BadZeroPoint { layer: at }
    );
    assert_eq!(refused(&|h| h.sections[0].truncate(8)), Error::BadLayer { layer: at });
    assert_eq!(refused(&|h| h.sections[0][17] = 0x80), Error::BadWeight { layer: at });
    assert_eq!(
        refused(&|h| h.sections[2][8..12].copy_from_slice(&5i32.to_le_bytes())),
        Error::BadRequantization { layer: at }
    );
    assert!(matches!(
        refused(&|h| h.sections[1][40..44].copy_from_slice(&i32::MAX.to_le_bytes())),
        Error::AccumulatorRange { layer, channel: 10 } if layer == at
    ));
}

/// The tie margin: version 7 when there is one (the oldest version that
/// holds it), read back and settable, its damage named; older blobs read
/// at 0, and one of an older version that has a margin is damaged.
#[test]
fn a_tie_margin_needs_version_7_and_reads_back() {
    use eomap::blob::testing::random_layers_with_head;
    use eomap::ops::cdf_head::{self, TieMargin};
    let head = arch::HEAD_LAYER;
    let at = head as u8;
    let margin = TieMargin {
        base: 1 << 16,
        per_step: 300,
    };
    let layers = random_layers_with_head(7, BITS, arch::HeadKind::Distribution);
    let plain_bytes = blob::encode(&layers, BITS);
    let plain = Weights::parse(&plain_bytes).unwrap();
    assert_eq!(plain.tie_margin(), Some(TieMargin::NONE));
    let mut leaning = layers.clone();
    leaning[head].set_tie_margin(margin);
    let bytes = blob::encode(&leaning, BITS);
    assert_eq!(bytes[4..6], blob::TIE_MARGIN_VERSION.to_le_bytes());
    assert_eq!(blob::TIE_MARGIN_VERSION, 7);
    let weights = Weights::parse(&bytes).unwrap();
    assert_eq!(weights.tie_margin(), Some(margin));
    // The field sits where the format table says.
    let record = HEADER_BYTES + head * RECORD_BYTES + blob::field::TIE_MARGIN;
    assert_eq!(
        bytes[record..record + 8],
        [65536i32.to_le_bytes(), 300i32.to_le_bytes()].concat()
    );
    // Set at run time like the trade-off; the same range the op takes.
    assert_eq!(plain.with_tie_margin(margin).unwrap().tie_margin(), Some(margin));
    assert_eq!(
        weights.with_tie_margin(TieMargin::NONE).unwrap().tie_margin(),
        Some(TieMargin::NONE)
    );
    for bad in [-1, cdf_head::MAX_TIE_MARGIN + 1] {
        for m in [
            TieMargin { base: bad, per_step: 0 },
            TieMargin { base: 0, per_step: bad },
        ] {
            assert_eq!(plain.with_tie_margin(m).unwrap_err(), Error::BadTradeoff { layer: at });
        }
    }
    let map_bytes = blob::encode(&blob::testing::random_layers(7, BITS), BITS);
    let map = Weights::parse(&map_bytes).unwrap();
    assert_eq!(map.tie_margin(), None);
    assert_eq!(
        map.with_tie_margin(TieMargin::NONE).unwrap_err(),
        Error::BadTradeoff { layer: at }
    );
    // A version-5 or -6 blob with a margin is damaged, not read without it.
    for version in [blob::DISTRIBUTION_VERSION, blob::PRIOR_OFFSETS_VERSION] {
        assert_eq!(
            Weights::parse(&encode_for(&leaning, version, arch::ARCH_HASH, 12)).unwrap_err(),
            Error::BadLayer { layer: at }
        );
    }
    // Out of range in the file: refused as the setter refuses.
    for slot in [
        (-1, 0),
        (cdf_head::MAX_TIE_MARGIN + 1, 0),
        (0, -1),
        (7, cdf_head::MAX_TIE_MARGIN + 1),
    ] {
        let mut bad = layers.clone();
        bad[head].requant[0] = slot;
        assert_eq!(
            Weights::parse(&blob::encode(&bad, BITS)).unwrap_err(),
            Error::BadTradeoff { layer: at },
            "{slot:?}"
        );
    }
    // The map head's slot is a requantization as before.
    let mut map_layers = blob::testing::random_layers(7, BITS);
    map_layers[head].requant[0] = (1 << 16, 0);
    assert_eq!(
        Weights::parse(&blob::encode(&map_layers, BITS)).unwrap_err(),
        Error::BadRequantization { layer: at }
    );
}

/// The interpolated table: version 8 when the head has one (the oldest
/// version that holds it), its code where the format table says, read
/// back as the op's format; an older blob with it is damaged, and a code
/// no kernel writes, or a table not of its format, is a bad table.
#[test]
fn an_interpolated_table_needs_version_8() {
    use eomap::blob::testing::random_layers_with_head;
    use eomap::ops::cdf_head::TableFormat;
    let head = arch::HEAD_LAYER;
    let at = head as u8;
    let layers = random_layers_with_head(7, BITS, arch::HeadKind::Distribution);
    let q16_bytes = blob::encode(&layers, BITS);
    let q16 = Weights::parse(&q16_bytes).unwrap();
    assert_eq!(q16.layer(head).unwrap().cdf_head().table_format, TableFormat::Q16);
    // The same probabilities as `Q24` entries.
    let mut q24 = layers.clone();
    q24[head].sections[blob::section::TABLE] = layers[head].sections[blob::section::TABLE]
        .chunks_exact(2)
        .flat_map(|e| ((u16::from_le_bytes([e[0], e[1]]) as u32) << 8).to_le_bytes())
        .collect();
    q24[head].set_table_format(TableFormat::Q24Interpolated);
    let bytes = blob::encode(&q24, BITS);
    assert_eq!(bytes[4..6], VERSION.to_le_bytes());
    assert_eq!(VERSION, 8);
    let weights = Weights::parse(&bytes).unwrap();
    assert_eq!(
        weights.layer(head).unwrap().cdf_head().table_format,
        TableFormat::Q24Interpolated
    );
    let record = HEADER_BYTES + head * RECORD_BYTES + blob::field::TABLE_FORMAT;
    assert_eq!(
        bytes[record..record + 8],
        [1i32.to_le_bytes(), 0i32.to_le_bytes()].concat()
    );
    // Older versions with it are damaged.
    for version in [
        blob::DISTRIBUTION_VERSION,
        blob::PRIOR_OFFSETS_VERSION,
        blob::TIE_MARGIN_VERSION,
    ] {
        assert_eq!(
            Weights::parse(&encode_for(&q24, version, arch::ARCH_HASH, BITS.bits() as u16)).unwrap_err(),
            Error::BadLayer { layer: at },
            "version {version}"
        );
    }
    // Codes no kernel writes, and tables of the other format's width.
    for slot in [(2, 0), (-1, 0), (1, 1), (0, 5)] {
        let mut bad = q24.clone();
        bad[head].requant[1] = slot;
        assert_eq!(
            Weights::parse(&blob::encode(&bad, BITS)).unwrap_err(),
            Error::BadTable { layer: at },
            "{slot:?}"
        );
    }
    let mut narrow = layers.clone();
    narrow[head].set_table_format(TableFormat::Q24Interpolated);
    assert!(matches!(
        Weights::parse(&blob::encode(&narrow, BITS)).unwrap_err(),
        Error::BadTable { .. } | Error::BadZeroPoint { .. }
    ));
}

/// The shipped blob read and written again through the one field table is
/// the same bytes: the typed views and named setters moved nothing.
#[cfg(feature = "bundled-weights")]
#[test]
fn the_shipped_blob_re_encodes_byte_for_byte() {
    let weights = Weights::parse(eomap::BUNDLED_BLOB).unwrap();
    let layers: Vec<blob::LayerParams> = weights.layers().iter().map(blob::LayerParams::from_record).collect();
    assert_eq!(blob::encode(&layers, weights.activations()), eomap::BUNDLED_BLOB);
    // Its head read through the typed view: the trade-off, margin and offsets of the accessors.
    let head = weights.layer(arch::HEAD_LAYER).unwrap().cdf_head();
    assert_eq!(Some(head.tradeoff), weights.tradeoff());
    assert_eq!(Some(head.tie_margin), weights.tie_margin());
    assert_eq!(head.prior_offsets.len(), eomap::ops::cdf_head::PRIOR_OFFSETS_BYTES);
    assert_eq!(head.head.bias.len(), 4 * arch::CDF_BINS);
}
