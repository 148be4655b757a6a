//! The weights-blob format of the heads, and its zero-copy, validating parser.
//!
//! A blob holds the six linear layers of the heads ([`crate::heads`]) in `f32` or in symmetric
//! int8. The firmware keeps it in flash (`include_bytes!`) and reads it in place: [`HeadsBlob`]
//! is a set of typed views over the `&[u8]`, nothing is copied.
//!
//! # Layout (version 1, all numbers little-endian)
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `b"GCHD"` |
//! | 4 | 2 | version, `1` |
//! | 6 | 1 | precision: `0` = f32, `1` = int8 |
//! | 7 | 1 | reserved, `0` |
//! | 8 | 4 | `C`, feature dimension |
//! | 12 | 4 | `H_p`, PriorMLP hidden width |
//! | 16 | 4 | `H_c`, correction-head hidden width |
//! | 20 | 4 | `H_i`, image-head hidden width |
//! | 24 | 4 | payload length in bytes (everything between the header and the CRC) |
//! | 28 | … | the six layers, in [`LayerId`] order |
//! | end−4 | 4 | CRC-32 (IEEE 802.3, as zlib's `crc32`) of every byte before it |
//!
//! A layer with `K` inputs and `N` outputs is stored as
//! - **f32**: weights `N×K` f32 row-major (one row per output), then bias `N` f32;
//! - **int8**: input-activation scale (1 f32, per tensor), weight scales `N` f32 (one per output
//!   channel), bias `N` f32, weights `N×K` i8 row-major, then zero padding to a multiple of 4
//!   bytes (so every f32 array of the next layer starts 4-aligned).
//!
//! int8 is symmetric: a real weight is `w_q · s_w[o]`, a real activation `x_q · s_x`, with
//! `w_q, x_q ∈ [−127, 127]` (−128 is rejected). A layer computes
//! `y[o] = (Σ_k w_q[o,k] · x_q[k]) as f32 · (s_w[o] · s_x) + b[o]` with an `i32` accumulator.
//!
//! # What validation guarantees
//! [`HeadsBlob::parse`] accepts a blob only if: the magic, version, precision and reserved byte
//! are right; every dimension is in `1..=`[`MAX_FEATURES`] / [`MAX_HIDDEN`]; the length is exactly
//! what the dimensions say; the CRC matches; every weight, bias and scale is finite; every scale
//! is `> 0`; no int8 weight is −128; and for every output row `127 · Σ_k |w_q[o,k]| ≤ i32::MAX`,
//! so no partial sum of an int8 dot product can overflow `i32` whatever the (clamped) input.

use core::fmt;

/// Magic bytes at the start of every heads blob.
pub const MAGIC: [u8; 4] = *b"GCHD";
/// The only version this parser reads.
pub const VERSION: u16 = 1;
/// Header size in bytes.
pub const HEADER_LEN: usize = 28;
/// CRC trailer size in bytes.
pub const CRC_LEN: usize = 4;
/// Largest feature dimension `C` a blob may declare.
pub const MAX_FEATURES: usize = 4096;
/// Largest hidden width (`H_p`, `H_c`, `H_i`) a blob may declare.
pub const MAX_HIDDEN: usize = 1024;
/// Largest magnitude of a quantized weight or activation (symmetric int8).
pub const QMAX: i32 = 127;

/// Number precision of the layers in a blob.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    /// 32-bit IEEE floats.
    F32,
    /// Symmetric int8 weights (per-output-channel scales) and activations (per-tensor scales).
    Int8,
}

impl Precision {
    /// The code of this precision in the blob header.
    pub fn code(self) -> u8 {
        match self {
            Precision::F32 => 0,
            Precision::Int8 => 1,
        }
    }
}

/// The dimensions of the heads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    /// Feature dimension `C` (backbone output, FiLM width).
    pub features: usize,
    /// PriorMLP hidden width `H_p`.
    pub prior_hidden: usize,
    /// Correction-head hidden width `H_c`.
    pub corr_hidden: usize,
    /// Image-head hidden width `H_i`.
    pub img_hidden: usize,
}

/// The six linear layers, in blob order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayerId {
    /// PriorMLP first layer, `3 → H_p` (then ReLU).
    Prior1 = 0,
    /// PriorMLP second layer, `H_p → 2C`: rows `0..C` give γ, rows `C..2C` give β.
    Prior2 = 1,
    /// Correction head first layer, `C → H_c` (then ReLU), on the FiLM-ed features.
    Corr1 = 2,
    /// Correction head second layer, `H_c → 3`: `h1, h2` (δx, δy before tanh), `h3` (τ logit).
    Corr2 = 3,
    /// Image head first layer, `C → H_i` (then ReLU), on the raw features.
    Img1 = 4,
    /// Image head second layer, `H_i → 3`, normalized to `g_img`.
    Img2 = 5,
}

/// All layers in blob order.
pub const LAYERS: [LayerId; 6] = [
    LayerId::Prior1,
    LayerId::Prior2,
    LayerId::Corr1,
    LayerId::Corr2,
    LayerId::Img1,
    LayerId::Img2,
];

impl Dims {
    /// `(inputs, outputs)` of a layer.
    pub fn shape(&self, layer: LayerId) -> (usize, usize) {
        match layer {
            LayerId::Prior1 => (3, self.prior_hidden),
            LayerId::Prior2 => (self.prior_hidden, 2 * self.features),
            LayerId::Corr1 => (self.features, self.corr_hidden),
            LayerId::Corr2 => (self.corr_hidden, 3),
            LayerId::Img1 => (self.features, self.img_hidden),
            LayerId::Img2 => (self.img_hidden, 3),
        }
    }

    /// Checks every dimension against the compile-time maxima.
    pub fn check(&self) -> Result<(), BlobError> {
        let ok = |v: usize, max: usize| (1..=max).contains(&v);
        if ok(self.features, MAX_FEATURES)
            && ok(self.prior_hidden, MAX_HIDDEN)
            && ok(self.corr_hidden, MAX_HIDDEN)
            && ok(self.img_hidden, MAX_HIDDEN)
        {
            Ok(())
        } else {
            Err(BlobError::DimsOutOfRange(*self))
        }
    }

    /// Bytes one layer takes in a blob of `precision`.
    pub fn layer_len(&self, layer: LayerId, precision: Precision) -> usize {
        let (k, n) = self.shape(layer);
        match precision {
            Precision::F32 => 4 * (n * k + n),
            Precision::Int8 => 4 * (1 + 2 * n) + pad4(n * k),
        }
    }

    /// Payload length (all layers) in bytes.
    pub fn payload_len(&self, precision: Precision) -> usize {
        LAYERS.iter().map(|&l| self.layer_len(l, precision)).sum()
    }

    /// Total blob length in bytes: header, payload, CRC.
    pub fn blob_len(&self, precision: Precision) -> usize {
        HEADER_LEN + self.payload_len(precision) + CRC_LEN
    }

    /// Number of multiply-accumulates of one inference of all six layers.
    pub fn macs(&self) -> usize {
        LAYERS
            .iter()
            .map(|&l| {
                let (k, n) = self.shape(l);
                k * n
            })
            .sum()
    }
}

/// Whether an int8 row with `Σ|w_q| = abs_sum` keeps every partial sum of `Σ w_q · x_q`
/// (with `|x_q| ≤ 127`) inside `i32`.
pub const fn row_fits_i32(abs_sum: u64) -> bool {
    abs_sum * QMAX as u64 <= i32::MAX as u64
}

// With the current maxima even a row of all-127 weights cannot overflow; the per-row check in
// `parse` still runs so that raising the maxima cannot silently break the guarantee.
const _: () = assert!(row_fits_i32((MAX_FEATURES as u64) * QMAX as u64));
const _: () = assert!(row_fits_i32((MAX_HIDDEN as u64) * QMAX as u64));

/// `n` rounded up to a multiple of 4.
pub(crate) const fn pad4(n: usize) -> usize {
    (n + 3) & !3
}

/// Why a blob was rejected.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BlobError {
    /// Shorter than its header and CRC, or than its dimensions say.
    Truncated {
        /// Bytes the blob should have (0 if the header itself is cut).
        expected: usize,
        /// Bytes it has.
        actual: usize,
    },
    /// Longer than its dimensions say (trailing bytes), or the payload length field disagrees.
    LengthMismatch {
        /// Bytes the dimensions say.
        expected: usize,
        /// Bytes it has (or the payload length field says, plus header and CRC).
        actual: usize,
    },
    /// The first four bytes are not [`MAGIC`].
    BadMagic([u8; 4]),
    /// A version this parser does not read.
    UnsupportedVersion(u16),
    /// Unknown precision code.
    BadPrecision(u8),
    /// Reserved header byte not zero.
    BadReserved(u8),
    /// A dimension is zero or above its compile-time maximum.
    DimsOutOfRange(Dims),
    /// The CRC-32 trailer does not match the bytes.
    ChecksumMismatch {
        /// CRC stored in the blob.
        stored: u32,
        /// CRC of the bytes.
        computed: u32,
    },
    /// A weight or bias is NaN or infinite.
    NonFiniteWeight(LayerId),
    /// A scale is NaN, infinite, zero or negative.
    BadScale(LayerId),
    /// An int8 weight is −128 (outside the symmetric range).
    WeightOutOfRange(LayerId),
    /// An output row's `127 · Σ|w_q|` exceeds `i32::MAX`: its accumulator could overflow.
    AccumulatorOverflow(LayerId),
}

impl fmt::Display for BlobError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BlobError::Truncated { expected, actual } => {
                write!(
                    f,
                    "heads blob truncated: {actual} bytes, expected {expected}"
                )
            }
            BlobError::LengthMismatch { expected, actual } => {
                write!(
                    f,
                    "heads blob length {actual} does not match its dimensions ({expected})"
                )
            }
            BlobError::BadMagic(m) => write!(f, "not a heads blob (magic {m:02x?})"),
            BlobError::UnsupportedVersion(v) => write!(f, "unsupported heads blob version {v}"),
            BlobError::BadPrecision(p) => write!(f, "unknown precision code {p}"),
            BlobError::BadReserved(r) => write!(f, "reserved header byte is {r}, not 0"),
            BlobError::DimsOutOfRange(d) => write!(f, "dimensions out of range: {d:?}"),
            BlobError::ChecksumMismatch { stored, computed } => {
                write!(
                    f,
                    "checksum mismatch: stored {stored:08x}, computed {computed:08x}"
                )
            }
            BlobError::NonFiniteWeight(l) => write!(f, "non-finite weight or bias in {l:?}"),
            BlobError::BadScale(l) => write!(f, "non-finite or non-positive scale in {l:?}"),
            BlobError::WeightOutOfRange(l) => write!(f, "int8 weight -128 in {l:?}"),
            BlobError::AccumulatorOverflow(l) => {
                write!(f, "int8 accumulator of {l:?} could overflow i32")
            }
        }
    }
}

impl core::error::Error for BlobError {}

/// The data of one layer, viewed in place.
#[derive(Clone, Copy, Debug)]
pub enum LayerData<'a> {
    /// f32 layer.
    F32 {
        /// `N×K` little-endian f32, row-major.
        weights: &'a [u8],
        /// `N` little-endian f32.
        bias: &'a [u8],
    },
    /// int8 layer.
    Int8 {
        /// Per-tensor input activation scale `s_x`.
        input_scale: f32,
        /// `N` little-endian f32 per-output-channel weight scales `s_w`.
        weight_scales: &'a [u8],
        /// `N` little-endian f32.
        bias: &'a [u8],
        /// `N×K` i8 (stored as bytes), row-major.
        weights: &'a [u8],
    },
}

/// One linear layer, viewed in place.
#[derive(Clone, Copy, Debug)]
pub struct Layer<'a> {
    /// Which layer.
    pub id: LayerId,
    /// Input width `K`.
    pub inputs: usize,
    /// Output width `N`.
    pub outputs: usize,
    /// Its numbers.
    pub data: LayerData<'a>,
}

/// A validated heads blob: typed views over the bytes it was parsed from.
#[derive(Clone, Copy, Debug)]
pub struct HeadsBlob<'a> {
    dims: Dims,
    precision: Precision,
    layers: [Layer<'a>; 6],
}

/// Reads the `i`-th little-endian f32 of `bytes`. Callers pass validated, in-range indices.
#[inline(always)]
pub(crate) fn f32_at(bytes: &[u8], i: usize) -> f32 {
    let b = &bytes[4 * i..4 * i + 4];
    f32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

fn u32_at(bytes: &[u8], off: usize) -> u32 {
    let b = &bytes[off..off + 4];
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// An iterator over the little-endian f32 of `bytes` (length a multiple of 4).
#[inline(always)]
pub(crate) fn f32s(bytes: &[u8]) -> impl Iterator<Item = f32> + '_ {
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

impl<'a> HeadsBlob<'a> {
    /// Parses and validates `bytes` (see the module docs for what is checked).
    pub fn parse(bytes: &'a [u8]) -> Result<Self, BlobError> {
        if bytes.len() < HEADER_LEN + CRC_LEN {
            return Err(BlobError::Truncated {
                expected: 0,
                actual: bytes.len(),
            });
        }
        let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
        if magic != MAGIC {
            return Err(BlobError::BadMagic(magic));
        }
        let version = u16::from_le_bytes([bytes[4], bytes[5]]);
        if version != VERSION {
            return Err(BlobError::UnsupportedVersion(version));
        }
        let precision = match bytes[6] {
            0 => Precision::F32,
            1 => Precision::Int8,
            p => return Err(BlobError::BadPrecision(p)),
        };
        if bytes[7] != 0 {
            return Err(BlobError::BadReserved(bytes[7]));
        }
        let dim = |off| u32_at(bytes, off) as usize;
        let dims = Dims {
            features: dim(8),
            prior_hidden: dim(12),
            corr_hidden: dim(16),
            img_hidden: dim(20),
        };
        dims.check()?;
        let expected = dims.blob_len(precision);
        let payload_field = dim(24);
        if bytes.len() < expected {
            return Err(BlobError::Truncated {
                expected,
                actual: bytes.len(),
            });
        }
        if bytes.len() > expected {
            return Err(BlobError::LengthMismatch {
                expected,
                actual: bytes.len(),
            });
        }
        if payload_field != dims.payload_len(precision) {
            return Err(BlobError::LengthMismatch {
                expected,
                actual: payload_field.saturating_add(HEADER_LEN + CRC_LEN),
            });
        }
        let body = &bytes[..expected - CRC_LEN];
        let stored = u32_at(bytes, expected - CRC_LEN);
        let computed = crate::crc32::crc32(body);
        if stored != computed {
            return Err(BlobError::ChecksumMismatch { stored, computed });
        }

        let mut off = HEADER_LEN;
        let mut layers = [Layer {
            id: LayerId::Prior1,
            inputs: 0,
            outputs: 0,
            data: LayerData::F32 {
                weights: &[],
                bias: &[],
            },
        }; 6];
        for (slot, &id) in layers.iter_mut().zip(LAYERS.iter()) {
            let (k, n) = dims.shape(id);
            let mut take = |len: usize| {
                let s = &body[off..off + len];
                off += len;
                s
            };
            let data = match precision {
                Precision::F32 => {
                    let weights = take(4 * n * k);
                    let bias = take(4 * n);
                    if !f32s(weights).chain(f32s(bias)).all(f32::is_finite) {
                        return Err(BlobError::NonFiniteWeight(id));
                    }
                    LayerData::F32 { weights, bias }
                }
                Precision::Int8 => {
                    let input_scale = f32_at(take(4), 0);
                    let weight_scales = take(4 * n);
                    let bias = take(4 * n);
                    let weights = take(n * k);
                    take(pad4(n * k) - n * k);
                    let good_scale = |s: f32| s.is_finite() && s > 0.0;
                    if !good_scale(input_scale) || !f32s(weight_scales).all(good_scale) {
                        return Err(BlobError::BadScale(id));
                    }
                    if !f32s(bias).all(f32::is_finite) {
                        return Err(BlobError::NonFiniteWeight(id));
                    }
                    for row in weights.chunks_exact(k) {
                        let mut abs_sum: u64 = 0;
                        for &w in row {
                            let w = w as i8;
                            if w == i8::MIN {
                                return Err(BlobError::WeightOutOfRange(id));
                            }
                            abs_sum += w.unsigned_abs() as u64;
                        }
                        if !row_fits_i32(abs_sum) {
                            return Err(BlobError::AccumulatorOverflow(id));
                        }
                    }
                    LayerData::Int8 {
                        input_scale,
                        weight_scales,
                        bias,
                        weights,
                    }
                }
            };
            *slot = Layer {
                id,
                inputs: k,
                outputs: n,
                data,
            };
        }
        Ok(HeadsBlob {
            dims,
            precision,
            layers,
        })
    }

    /// The dimensions the blob declares.
    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// The precision of its layers.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// One layer.
    pub fn layer(&self, id: LayerId) -> &Layer<'a> {
        &self.layers[id as usize]
    }
}

/// Writing blobs: the inverse of [`HeadsBlob::parse`], for tests, tools and the trainer.
///
/// Still `no_std` and allocation-free: it writes into a caller's buffer of
/// [`Dims::blob_len`] bytes. `gravcal-host` wraps it with `Vec` (`gravcal_host::heads_blob`).
#[cfg(any(test, feature = "blob-writer"))]
pub mod writer {
    use super::*;

    /// One layer's f32 numbers: `weights` is `N×K` row-major, `bias` is `N`.
    #[derive(Clone, Copy, Debug)]
    pub struct LayerF32<'w> {
        /// `N×K` row-major.
        pub weights: &'w [f32],
        /// `N`.
        pub bias: &'w [f32],
    }

    /// Why a blob could not be written.
    #[derive(Clone, Copy, Debug, PartialEq)]
    pub enum WriteError {
        /// Dimensions out of range.
        Dims(BlobError),
        /// A layer's slices do not match its shape.
        Shape(LayerId),
        /// The output buffer is not exactly [`Dims::blob_len`] bytes.
        BufferLen {
            /// Bytes needed.
            needed: usize,
        },
        /// A weight, bias or activation scale is not finite (or a scale not positive).
        NotFinite(LayerId),
    }

    struct Out<'o> {
        buf: &'o mut [u8],
        off: usize,
    }

    impl Out<'_> {
        fn bytes(&mut self, b: &[u8]) {
            self.buf[self.off..self.off + b.len()].copy_from_slice(b);
            self.off += b.len();
        }
        fn f32(&mut self, v: f32) {
            self.bytes(&v.to_le_bytes());
        }
        fn u32(&mut self, v: u32) {
            self.bytes(&v.to_le_bytes());
        }
    }

    fn header(out: &mut Out<'_>, dims: &Dims, precision: Precision) {
        out.bytes(&MAGIC);
        out.bytes(&VERSION.to_le_bytes());
        out.bytes(&[precision.code(), 0]);
        for d in [
            dims.features,
            dims.prior_hidden,
            dims.corr_hidden,
            dims.img_hidden,
            dims.payload_len(precision),
        ] {
            out.u32(d as u32);
        }
    }

    fn check(
        dims: &Dims,
        layers: &[LayerF32<'_>; 6],
        precision: Precision,
        out: &[u8],
    ) -> Result<(), WriteError> {
        dims.check().map_err(WriteError::Dims)?;
        for (l, &id) in layers.iter().zip(LAYERS.iter()) {
            let (k, n) = dims.shape(id);
            if l.weights.len() != n * k || l.bias.len() != n {
                return Err(WriteError::Shape(id));
            }
            if !l.weights.iter().chain(l.bias).all(|v| v.is_finite()) {
                return Err(WriteError::NotFinite(id));
            }
        }
        let needed = dims.blob_len(precision);
        if out.len() != needed {
            return Err(WriteError::BufferLen { needed });
        }
        Ok(())
    }

    fn finish(out: &mut Out<'_>) -> usize {
        let crc = crate::crc32::crc32(&out.buf[..out.off]);
        out.u32(crc);
        out.off
    }

    /// Writes an f32 blob into `out` (exactly `dims.blob_len(Precision::F32)` bytes).
    pub fn write_f32(
        dims: &Dims,
        layers: &[LayerF32<'_>; 6],
        out: &mut [u8],
    ) -> Result<usize, WriteError> {
        check(dims, layers, Precision::F32, out)?;
        let mut o = Out { buf: out, off: 0 };
        header(&mut o, dims, Precision::F32);
        for l in layers {
            l.weights.iter().chain(l.bias).for_each(|&v| o.f32(v));
        }
        Ok(finish(&mut o))
    }

    /// Symmetric int8 weight scale of one output row: `max|w| / 127`, or 1 for an all-zero row.
    pub fn row_scale(row: &[f32]) -> f32 {
        let m = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        if m > 0.0 { m / QMAX as f32 } else { 1.0 }
    }

    /// Quantizes `w` with scale `s` to `[−127, 127]`, rounding half away from zero.
    pub fn quantize_weight(w: f32, s: f32) -> i8 {
        libm::roundf(w / s).clamp(-(QMAX as f32), QMAX as f32) as i8
    }

    /// Writes an int8 blob into `out` (exactly `dims.blob_len(Precision::Int8)` bytes).
    ///
    /// Weights get per-output-channel scales `max|w_row| / 127`; `input_scales[i]` is layer
    /// `i`'s per-tensor activation scale (calibrated by the caller: typically the largest
    /// `|x|` seen at that layer's input on calibration data, over 127).
    pub fn write_int8(
        dims: &Dims,
        layers: &[LayerF32<'_>; 6],
        input_scales: &[f32; 6],
        out: &mut [u8],
    ) -> Result<usize, WriteError> {
        check(dims, layers, Precision::Int8, out)?;
        for (&s, &id) in input_scales.iter().zip(LAYERS.iter()) {
            if !(s.is_finite() && s > 0.0) {
                return Err(WriteError::NotFinite(id));
            }
        }
        let mut o = Out { buf: out, off: 0 };
        header(&mut o, dims, Precision::Int8);
        for ((l, &id), &s_x) in layers.iter().zip(LAYERS.iter()).zip(input_scales) {
            let (k, n) = dims.shape(id);
            o.f32(s_x);
            for row in l.weights.chunks_exact(k) {
                o.f32(row_scale(row));
            }
            l.bias.iter().for_each(|&v| o.f32(v));
            for row in l.weights.chunks_exact(k) {
                let s = row_scale(row);
                for &w in row {
                    o.bytes(&[quantize_weight(w, s) as u8]);
                }
            }
            for _ in n * k..pad4(n * k) {
                o.bytes(&[0]);
            }
        }
        Ok(finish(&mut o))
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::test_support::{Model, small_dims};
    use std::vec::Vec;

    fn fix_crc(b: &mut [u8]) {
        let n = b.len() - CRC_LEN;
        let crc = crate::crc32::crc32(&b[..n]);
        b[n..].copy_from_slice(&crc.to_le_bytes());
    }

    fn blobs() -> (Vec<u8>, Vec<u8>) {
        let m = Model::random(small_dims(), 7);
        let calib = [(crate::test_support::Rng(1).unit(), std::vec![1.0; 96])];
        (m.f32_blob(), m.int8_blob(&calib))
    }

    #[test]
    fn round_trips_dims_precision_and_values() {
        let (f, q) = blobs();
        let bf = HeadsBlob::parse(&f).unwrap();
        let bq = HeadsBlob::parse(&q).unwrap();
        assert_eq!(bf.dims(), small_dims());
        assert_eq!(bf.precision(), Precision::F32);
        assert_eq!(bq.precision(), Precision::Int8);
        assert_eq!(f.len(), small_dims().blob_len(Precision::F32));
        assert_eq!(q.len() % 4, 0);
        let m = Model::random(small_dims(), 7);
        let LayerData::F32 { weights, bias } = bf.layer(LayerId::Corr1).data else {
            panic!("f32 layer expected")
        };
        assert_eq!(f32_at(weights, 5), m.w[2][5]);
        assert_eq!(f32_at(bias, 3), m.b[2][3]);
        assert_eq!(bq.layer(LayerId::Prior2).outputs, 2 * 96);
    }

    #[test]
    fn rejects_each_corruption() {
        let (f, q) = blobs();
        let parse = |b: &[u8]| HeadsBlob::parse(b).map(|_| ()).unwrap_err();

        let mut b = q.clone();
        b[0] = b'X';
        assert!(matches!(parse(&b), BlobError::BadMagic(_)));
        let mut b = q.clone();
        b[4] = 2;
        assert_eq!(parse(&b), BlobError::UnsupportedVersion(2));
        let mut b = q.clone();
        b[6] = 9;
        assert_eq!(parse(&b), BlobError::BadPrecision(9));
        let mut b = q.clone();
        b[7] = 1;
        assert_eq!(parse(&b), BlobError::BadReserved(1));

        assert!(matches!(
            parse(&q[..10]),
            BlobError::Truncated { expected: 0, .. }
        ));
        assert!(matches!(
            parse(&q[..q.len() - 1]),
            BlobError::Truncated { .. }
        ));
        let mut b = q.clone();
        b.push(0);
        assert!(matches!(parse(&b), BlobError::LengthMismatch { .. }));
        let mut b = q.clone();
        b[24] ^= 4;
        assert!(matches!(parse(&b), BlobError::LengthMismatch { .. }));

        for bad in [0u32, (MAX_FEATURES + 1) as u32] {
            let mut b = q.clone();
            b[8..12].copy_from_slice(&bad.to_le_bytes());
            assert!(matches!(parse(&b), BlobError::DimsOutOfRange(_)));
        }
        let mut b = q.clone();
        b[20..24].copy_from_slice(&((MAX_HIDDEN + 1) as u32).to_le_bytes());
        assert!(matches!(parse(&b), BlobError::DimsOutOfRange(_)));

        // One flipped bit anywhere in the payload is caught by the CRC.
        for pos in [HEADER_LEN, q.len() / 2, q.len() - CRC_LEN - 1] {
            let mut b = q.clone();
            b[pos] ^= 0x10;
            assert!(
                matches!(parse(&b), BlobError::ChecksumMismatch { .. }),
                "{pos}"
            );
        }

        // Semantically bad but correctly checksummed blobs.
        let n1 = small_dims().prior_hidden;
        for (pos, v) in [
            (HEADER_LEN, f32::NAN),
            (HEADER_LEN + 4, 0.0),
            (HEADER_LEN + 8, -1.0),
        ] {
            let mut b = q.clone();
            b[pos..pos + 4].copy_from_slice(&v.to_le_bytes());
            fix_crc(&mut b);
            assert_eq!(parse(&b), BlobError::BadScale(LayerId::Prior1), "{pos}");
        }
        let bias0 = HEADER_LEN + 4 * (1 + n1);
        let mut b = q.clone();
        b[bias0..bias0 + 4].copy_from_slice(&f32::INFINITY.to_le_bytes());
        fix_crc(&mut b);
        assert_eq!(parse(&b), BlobError::NonFiniteWeight(LayerId::Prior1));
        let w0 = HEADER_LEN + 4 * (1 + 2 * n1);
        let mut b = q.clone();
        b[w0] = 0x80; // -128
        fix_crc(&mut b);
        assert_eq!(parse(&b), BlobError::WeightOutOfRange(LayerId::Prior1));

        let mut b = f.clone();
        b[HEADER_LEN..HEADER_LEN + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        fix_crc(&mut b);
        assert_eq!(parse(&b), BlobError::NonFiniteWeight(LayerId::Prior1));
    }

    /// No input makes the parser panic: every truncation, and seeded random byte edits (with
    /// and without a fixed-up CRC, so the semantic checks are reached too).
    #[test]
    fn parser_never_panics_on_hostile_bytes() {
        let (f, q) = blobs();
        for b in [&f, &q] {
            for n in 0..b.len() {
                assert!(HeadsBlob::parse(&b[..n]).is_err());
            }
        }
        let mut rng = crate::test_support::Rng(99);
        for i in 0..2000 {
            let mut b = if i % 2 == 0 { f.clone() } else { q.clone() };
            for _ in 0..1 + rng.next_u64() % 4 {
                let pos = (rng.next_u64() % b.len() as u64) as usize;
                b[pos] = rng.next_u64() as u8;
            }
            if i % 3 != 0 {
                fix_crc(&mut b);
            }
            if let Ok(blob) = HeadsBlob::parse(&b) {
                // Whatever passed validation runs without NaN or a non-unit output.
                let mut s = crate::heads::Scratch::<96, 32>::new();
                let g = crate::test_support::Rng(i).unit();
                let feats = std::vec![0.7f32; 96];
                if let Ok(o) =
                    crate::heads::infer(&blob, &g, crate::heads::Features::F32(&feats), &mut s)
                {
                    assert!(o.tau.is_finite() && (0.0..=1.0).contains(&o.tau));
                    assert!((o.g_img.norm() - 1.0).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn accumulator_bound_is_checked_where_it_bites() {
        assert!(row_fits_i32(4096 * 127));
        assert!(row_fits_i32(i32::MAX as u64 / 127));
        assert!(!row_fits_i32(i32::MAX as u64 / 127 + 1));
    }

    #[test]
    fn writer_rejects_bad_input() {
        use writer::*;
        let m = Model::random(small_dims(), 3);
        let mut out = std::vec![0u8; 10];
        assert!(matches!(
            write_f32(&m.dims, &m.layers(), &mut out),
            Err(WriteError::BufferLen { .. })
        ));
        let mut out = std::vec![0u8; m.dims.blob_len(Precision::Int8)];
        assert_eq!(
            write_int8(
                &m.dims,
                &m.layers(),
                &[1.0, 1.0, f32::NAN, 1.0, 1.0, 1.0],
                &mut out
            ),
            Err(WriteError::NotFinite(LayerId::Corr1))
        );
        assert_eq!(quantize_weight(1.0, 1.0 / 127.0), 127);
        assert_eq!(quantize_weight(-2.0, 1.0 / 127.0), -127);
        assert_eq!(quantize_weight(0.5, 1.0), 1);
    }
}
