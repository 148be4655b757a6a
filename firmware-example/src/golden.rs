//! Reader of `frames.bin` (`assets/`, or `assets-mav/` with the `mav` feature), written on the host by `gravcal-firmware-assets`
//! (gravcal-host/src/firmware_assets.rs, which documents the same layout).
//!
//! The feature vectors in it are **real**: EfficientNet-Lite0 features of frames the host
//! rendered from a held-out panorama at the simulator's true orientations, quantized with the
//! trained int8 image head's input scale.
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `b"GCFR"` |
//! | 4 | 4 | version `3` |
//! | 8 | 4 | `n_frames` |
//! | 12 | 4 | `C` of the int8 heads |
//! | 16 | 4 | `C_small` of the f32 heads (they read the first `C_small` features) |
//! | 20 | 4 | IMU samples per camera frame |
//! | 24 | 4 | simulator seed (u32) |
//! | 28 | 4 | simulator duration, s (f32) |
//! | 32 | 36 | `R_imu→cam`, 9 f32 row-major |
//! | 68 | 4 | feature scale (f32): `f = q · scale` |
//! | 72 | 4 | platform: 0 phone (hand-held), 1 MAV (multirotor cruise); see `imu_source` |
//! | 76 | … | `n_frames` records |
//!
//! A record: `imu_index` (u32, the sample after whose update the frame is taken), `g_imu` of the
//! host's Mahony (3 f32), `g_prior_cam = R g_imu` (3 f32), the true gravity `g_true_cam` (3 f32),
//! features (`C` i8, zero-padded to a multiple of 4), then the expected outputs of the int8 heads
//! and of the f32 heads ([`EXPECTED_LEN`] f32 each, see [`Expected`]).

/// f32 values of one expected-output set.
pub const EXPECTED_LEN: usize = 18;
/// Header size.
pub const HEADER_LEN: usize = 76;

/// Expected outputs of one inference, in record order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Expected {
    /// Correction-head logits h1..h3.
    pub corr_logits: [f32; 3],
    /// Image-head raw output.
    pub img_raw: [f32; 3],
    /// δx, δy (rad), τ.
    pub delta_x: f32,
    /// δy.
    pub delta_y: f32,
    /// τ.
    pub tau: f32,
    /// g_img.
    pub g_img: [f32; 3],
    /// g_corr.
    pub g_corr: [f32; 3],
    /// Fused g_cam.
    pub g_cam: [f32; 3],
}

impl Expected {
    /// All 18 values in record order.
    pub fn values(&self) -> [f32; EXPECTED_LEN] {
        let mut v = [0.0; EXPECTED_LEN];
        v[0..3].copy_from_slice(&self.corr_logits);
        v[3..6].copy_from_slice(&self.img_raw);
        v[6] = self.delta_x;
        v[7] = self.delta_y;
        v[8] = self.tau;
        v[9..12].copy_from_slice(&self.g_img);
        v[12..15].copy_from_slice(&self.g_corr);
        v[15..18].copy_from_slice(&self.g_cam);
        v
    }

    fn from_values(v: &[f32; EXPECTED_LEN]) -> Self {
        let t = |i: usize| [v[i], v[i + 1], v[i + 2]];
        Expected {
            corr_logits: t(0),
            img_raw: t(3),
            delta_x: v[6],
            delta_y: v[7],
            tau: v[8],
            g_img: t(9),
            g_corr: t(12),
            g_cam: t(15),
        }
    }
}

/// The header.
#[derive(Clone, Copy, Debug)]
pub struct Header {
    /// Number of frames.
    pub n_frames: usize,
    /// Feature dimension of the int8 heads.
    pub features: usize,
    /// Feature dimension of the f32 heads.
    pub features_small: usize,
    /// IMU samples per camera frame.
    pub samples_per_frame: usize,
    /// Simulator seed.
    pub seed: u32,
    /// Simulator duration, s.
    pub duration_s: f32,
    /// IMU → camera rotation, row-major.
    pub r_imu_to_cam: [f32; 9],
    /// Feature scale.
    pub feature_scale: f32,
    /// The simulated platform of the stream.
    pub platform: crate::imu_source::Platform,
}

/// One frame record, viewed in place.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    /// Index of the IMU sample after which the frame is taken.
    pub imu_index: usize,
    /// Host Mahony gravity, IMU frame.
    pub g_imu: [f32; 3],
    /// Host prior in the camera frame.
    pub g_prior_cam: [f32; 3],
    /// True gravity in the camera frame (the simulator's orientation the frame was rendered at).
    pub g_true_cam: [f32; 3],
    /// Quantized features (`u8` storage of `i8`).
    pub features: &'a [u8],
    /// Expected int8 outputs.
    pub int8: Expected,
    /// Expected f32 outputs.
    pub f32: Expected,
}

/// Why `frames.bin` is unusable.
#[derive(Clone, Copy, Debug)]
pub enum GoldenError {
    /// Wrong magic or version.
    BadHeader,
    /// A platform id this firmware does not know.
    UnknownPlatform(u32),
    /// Length does not match the header.
    BadLength,
}

impl core::fmt::Display for GoldenError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            GoldenError::BadHeader => f.write_str("not a frames file of version 3 (magic GCFR)"),
            GoldenError::UnknownPlatform(id) => write!(f, "unknown platform id {id}"),
            GoldenError::BadLength => f.write_str("length does not match the header"),
        }
    }
}

fn u32_at(b: &[u8], off: usize) -> u32 {
    u32::from_le_bytes([b[off], b[off + 1], b[off + 2], b[off + 3]])
}

fn f32_at(b: &[u8], off: usize) -> f32 {
    f32::from_bits(u32_at(b, off))
}

fn f32x3(b: &[u8], off: usize) -> [f32; 3] {
    [f32_at(b, off), f32_at(b, off + 4), f32_at(b, off + 8)]
}

/// The frames file, validated.
pub struct Golden<'a> {
    /// Header.
    pub header: Header,
    bytes: &'a [u8],
    record_len: usize,
}

impl<'a> Golden<'a> {
    /// Validates the header and the length.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, GoldenError> {
        if bytes.len() < HEADER_LEN || &bytes[0..4] != b"GCFR" || u32_at(bytes, 4) != 3 {
            return Err(GoldenError::BadHeader);
        }
        let id = u32_at(bytes, 72);
        let platform =
            crate::imu_source::Platform::from_id(id).ok_or(GoldenError::UnknownPlatform(id))?;
        let header = Header {
            n_frames: u32_at(bytes, 8) as usize,
            features: u32_at(bytes, 12) as usize,
            features_small: u32_at(bytes, 16) as usize,
            samples_per_frame: u32_at(bytes, 20) as usize,
            seed: u32_at(bytes, 24),
            duration_s: f32_at(bytes, 28),
            r_imu_to_cam: core::array::from_fn(|i| f32_at(bytes, 32 + 4 * i)),
            feature_scale: f32_at(bytes, 68),
            platform,
        };
        let record_len = 4 + 36 + header.features.div_ceil(4) * 4 + 8 * EXPECTED_LEN;
        if bytes.len() != HEADER_LEN + header.n_frames * record_len
            || header.features_small > header.features
        {
            return Err(GoldenError::BadLength);
        }
        Ok(Golden {
            header,
            bytes,
            record_len,
        })
    }

    /// Frame `i` (`i < n_frames`).
    pub fn frame(&self, i: usize) -> Frame<'a> {
        let b = &self.bytes[HEADER_LEN + i * self.record_len..][..self.record_len];
        let c = self.header.features;
        let feat_end = 40 + c.div_ceil(4) * 4;
        let exp = |off: usize| {
            let v: [f32; EXPECTED_LEN] = core::array::from_fn(|k| f32_at(b, off + 4 * k));
            Expected::from_values(&v)
        };
        Frame {
            imu_index: u32_at(b, 0) as usize,
            g_imu: f32x3(b, 4),
            g_prior_cam: f32x3(b, 16),
            g_true_cam: f32x3(b, 28),
            features: &b[40..40 + c],
            int8: exp(feat_end),
            f32: exp(feat_end + 4 * EXPECTED_LEN),
        }
    }
}
