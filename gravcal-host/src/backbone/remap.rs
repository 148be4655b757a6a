//! The fused undistort + resize + normalize remap: one precomputed table maps a raw RGB
//! frame (e.g. 1920×1440, any distortion) straight to the network's normalized planar
//! 224×224 input, as the paper's latency section describes.
//!
//! # The target camera
//! The network sees an ideal pinhole camera with the *same optical centre and orientation*
//! as the source camera: no rotation is applied, only the lens distortion is removed and the
//! image resampled. A direction in the camera frame, gravity among them, is therefore the
//! same vector for the source and the target camera: the re-projection leaves `g_cam`
//! unchanged and the labels need no correction.
//!
//! The target's principal point is the centre of the output image. Its field of view is the
//! largest one, centred on the optical axis, that stays inside the source image along the
//! horizontal and vertical through the principal point: for each axis the half-angle is the
//! smaller of the two sides' (rays of the border pixel centres, distortion inverted), capped
//! at [`TargetSpec::max_half_fov_deg`] (wide fisheye lenses). Then:
//! - [`Aspect::CenterCrop`] (default): square pixels; the focal length is set by the smaller
//!   of the two half-angles, so a 4:3 frame gives a centred square crop of its full height
//!   (the usual ImageNet centre crop);
//! - [`Aspect::Stretch`]: each axis keeps its own field of view (fx ≠ fy), like resizing
//!   the whole frame to 224×224.
//!
//! Output pixels whose ray lands outside the source image (corners, with strong pincushion
//! distortion) are black (value 0 before normalization).
//!
//! # Sampling and normalization
//! Bilinear, from the 4 neighbours of the projected point, then `(v − mean_c) / std_c` per
//! channel, in one pass. Large downscales (1920 → 224) alias, as bilinear sampling does.

use super::camera::{Camera, CameraError};
use super::manifest::Manifest;

/// How the target field of view follows the source's aspect ratio.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Aspect {
    #[default]
    CenterCrop,
    Stretch,
}

/// The output of the remap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetSpec {
    pub width: usize,
    pub height: usize,
    pub aspect: Aspect,
    /// Cap on the half field of view, degrees (default 60: at most 120° across).
    pub max_half_fov_deg: f64,
}

impl Default for TargetSpec {
    fn default() -> Self {
        TargetSpec {
            width: 224,
            height: 224,
            aspect: Aspect::CenterCrop,
            max_half_fov_deg: 60.0,
        }
    }
}

/// Per-channel `(v − mean) / std`, on the 0..=255 scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normalization {
    pub mean: [f32; 3],
    pub std: [f32; 3],
}

impl Normalization {
    pub fn from_manifest(m: &Manifest) -> Self {
        Normalization {
            mean: m.mean,
            std: m.std,
        }
    }
}

/// Why a table could not be built or applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RemapError {
    #[error(transparent)]
    Camera(#[from] CameraError),
    #[error("frame is {found_w}×{found_h}, but the camera intrinsics are for {want_w}×{want_h}")]
    FrameSize {
        found_w: usize,
        found_h: usize,
        want_w: usize,
        want_h: usize,
    },
    #[error("frame buffer holds {found} bytes, expected {expected} (RGB8)")]
    BufferLength { found: usize, expected: usize },
    #[error("output buffer holds {found} values, expected {expected}")]
    OutputLength { found: usize, expected: usize },
    #[error("target size {0}×{1} is empty")]
    TargetSize(usize, usize),
    #[error("invalid normalization (std must be finite and positive, mean finite)")]
    Normalization,
    #[error("invalid target field of view cap {0}° (must be in (0, 90))")]
    Fov(f64),
}

/// The ideal pinhole the network sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetPinhole {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl TargetPinhole {
    /// The ray of output pixel `(u, v)` (not normalized, z = 1).
    pub fn ray(&self, u: f64, v: f64) -> [f64; 3] {
        [(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0]
    }

    /// Chooses the target for `src` as the module documentation describes.
    pub fn for_source(src: &Camera, spec: &TargetSpec) -> Result<Self, RemapError> {
        src.validate()?;
        if spec.width == 0 || spec.height == 0 {
            return Err(RemapError::TargetSize(spec.width, spec.height));
        }
        if !(spec.max_half_fov_deg > 0.0 && spec.max_half_fov_deg < 90.0) {
            return Err(RemapError::Fov(spec.max_half_fov_deg));
        }
        let cap = spec.max_half_fov_deg.to_radians();
        let (w, h) = ((src.width - 1) as f64, (src.height - 1) as f64);
        let cy = src.cy.clamp(0.0, h);
        let cx = src.cx.clamp(0.0, w);
        let angle_x = |u: f64| -> Result<f64, RemapError> {
            let r = src.unproject(u, cy)?;
            Ok(r[0].abs().atan2(r[2]))
        };
        let angle_y = |v: f64| -> Result<f64, RemapError> {
            let r = src.unproject(cx, v)?;
            Ok(r[1].abs().atan2(r[2]))
        };
        let hx = angle_x(0.0)?.min(angle_x(w)?).min(cap).max(1e-3);
        let hy = angle_y(0.0)?.min(angle_y(h)?).min(cap).max(1e-3);
        let (ow, oh) = (spec.width as f64, spec.height as f64);
        let (fx, fy) = match spec.aspect {
            Aspect::Stretch => (ow / 2.0 / hx.tan(), oh / 2.0 / hy.tan()),
            Aspect::CenterCrop => {
                // Square pixels: the focal length that fits both half-angles.
                let f = (ow / 2.0 / hx.tan()).max(oh / 2.0 / hy.tan());
                (f, f)
            }
        };
        Ok(TargetPinhole {
            width: spec.width,
            height: spec.height,
            fx,
            fy,
            cx: (ow - 1.0) / 2.0,
            cy: (oh - 1.0) / 2.0,
        })
    }
}

/// Which loop [`RemapTable::apply`] runs on this build: `"sse2"` on x86-64, else `"portable"`
/// (`gravcal bench` prints it beside the remap time).
pub const KERNEL: &str = if cfg!(target_arch = "x86_64") {
    "sse2"
} else {
    "portable"
};

/// How many output pixels ahead the SSE2 kernel prefetches the source: about 13 cache lines
/// of a 1920-pixel row at the usual 8.6-pixel step (16 to 64 measured alike; 8 and 448 slower).
#[cfg(target_arch = "x86_64")]
const PREFETCH_TAPS: usize = 32;

/// One output pixel: byte offset of the top-left neighbour in the RGB8 frame and the
/// bilinear weights of (top-left, top-right, bottom-left, bottom-right).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Tap {
    offset: u32,
    w: [f32; 4],
}

/// The precomputed table for one (source camera, target, normalization).
#[derive(Debug, Clone, PartialEq)]
pub struct RemapTable {
    src_width: usize,
    src_height: usize,
    target: TargetPinhole,
    taps: Vec<Tap>,
    /// Per channel: `1 / std`, `−mean / std`.
    scale: [f32; 3],
    bias: [f32; 3],
}

/// Where output pixel `(u, v)` samples the source, as `(x, y)` pixel coordinates, or `None`
/// outside the source image (the table writes black there).
pub fn source_point(
    src: &Camera,
    target: &TargetPinhole,
    u: usize,
    v: usize,
) -> Option<(f64, f64)> {
    let (x, y) = src.project(target.ray(u as f64, v as f64))?;
    let (w, h) = ((src.width - 1) as f64, (src.height - 1) as f64);
    (x >= 0.0 && y >= 0.0 && x <= w && y <= h).then_some((x, y))
}

impl RemapTable {
    /// The table from `src` to the input of the backbone described by `manifest`: the default
    /// [`TargetSpec`] at the manifest's input size, with its normalization fused in.
    pub fn for_manifest(src: &Camera, manifest: &Manifest) -> Result<Self, RemapError> {
        let spec = TargetSpec {
            width: manifest.input_width,
            height: manifest.input_height,
            ..TargetSpec::default()
        };
        Self::new(src, &spec, &Normalization::from_manifest(manifest))
    }

    /// Builds the table.
    pub fn new(src: &Camera, spec: &TargetSpec, norm: &Normalization) -> Result<Self, RemapError> {
        if norm.mean.iter().any(|m| !m.is_finite())
            || norm.std.iter().any(|s| !s.is_finite() || *s <= 0.0)
        {
            return Err(RemapError::Normalization);
        }
        if src.width < 2 || src.height < 2 {
            return Err(RemapError::Camera(CameraError::EmptySize {
                width: src.width,
                height: src.height,
            }));
        }
        let target = TargetPinhole::for_source(src, spec)?;
        let mut taps = Vec::with_capacity(spec.width * spec.height);
        for v in 0..spec.height {
            for u in 0..spec.width {
                let tap = match source_point(src, &target, u, v) {
                    None => Tap {
                        offset: 0,
                        w: [0.0; 4],
                    },
                    Some((x, y)) => {
                        // Keep x0 + 1 and y0 + 1 inside the image at the last column/row.
                        let x0 = (x.floor() as usize).min(src.width - 2);
                        let y0 = (y.floor() as usize).min(src.height - 2);
                        let (ax, ay) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
                        Tap {
                            offset: ((y0 * src.width + x0) * 3) as u32,
                            w: [
                                (1.0 - ax) * (1.0 - ay),
                                ax * (1.0 - ay),
                                (1.0 - ax) * ay,
                                ax * ay,
                            ],
                        }
                    }
                };
                taps.push(tap);
            }
        }
        let scale = norm.std.map(|s| 1.0 / s);
        let bias = [0, 1, 2].map(|c| -norm.mean[c] / norm.std[c]);
        Ok(RemapTable {
            src_width: src.width,
            src_height: src.height,
            target,
            taps,
            scale,
            bias,
        })
    }

    /// The target camera the table renders.
    pub fn target(&self) -> &TargetPinhole {
        &self.target
    }

    /// Source frame size the table expects.
    pub fn source_size(&self) -> (usize, usize) {
        (self.src_width, self.src_height)
    }

    /// Number of `f32` values one output image takes (3 × H × W).
    pub fn output_len(&self) -> usize {
        3 * self.target.width * self.target.height
    }

    /// Remaps an RGB8 frame (`width × height × 3` bytes, row-major, interleaved) into `out`,
    /// planar CHW `f32`, normalized. On x86-64 an SSE2 kernel does it (bit-identical to
    /// [`RemapTable::apply_portable`]).
    pub fn apply(
        &self,
        frame: &[u8],
        width: usize,
        height: usize,
        out: &mut [f32],
    ) -> Result<(), RemapError> {
        self.check(frame, width, height, out)?;
        #[cfg(target_arch = "x86_64")]
        // SAFETY: SSE2 is part of the x86-64 baseline; every x86-64 CPU has it.
        unsafe {
            self.apply_sse2(frame, width * 3, out)
        };
        #[cfg(not(target_arch = "x86_64"))]
        self.portable(frame, width * 3, out);
        Ok(())
    }

    /// [`RemapTable::apply`] with the portable per-pixel loop, on every target.
    pub fn apply_portable(
        &self,
        frame: &[u8],
        width: usize,
        height: usize,
        out: &mut [f32],
    ) -> Result<(), RemapError> {
        self.check(frame, width, height, out)?;
        self.portable(frame, width * 3, out);
        Ok(())
    }

    fn check(
        &self,
        frame: &[u8],
        width: usize,
        height: usize,
        out: &[f32],
    ) -> Result<(), RemapError> {
        if (width, height) != (self.src_width, self.src_height) {
            return Err(RemapError::FrameSize {
                found_w: width,
                found_h: height,
                want_w: self.src_width,
                want_h: self.src_height,
            });
        }
        let expected = width * height * 3;
        if frame.len() != expected {
            return Err(RemapError::BufferLength {
                found: frame.len(),
                expected,
            });
        }
        if out.len() != self.output_len() {
            return Err(RemapError::OutputLength {
                found: out.len(),
                expected: self.output_len(),
            });
        }
        Ok(())
    }

    /// The per-pixel loop; `row` is the frame's row stride in bytes, sizes are checked.
    fn portable(&self, frame: &[u8], row: usize, out: &mut [f32]) {
        let plane = self.taps.len();
        let (r_out, rest) = out.split_at_mut(plane);
        let (g_out, b_out) = rest.split_at_mut(plane);
        let outs = r_out.iter_mut().zip(g_out.iter_mut()).zip(b_out.iter_mut());
        for (tap, ((r, g), b)) in self.taps.iter().zip(outs) {
            if let Some([vr, vg, vb]) = self.pixel(tap, frame, row) {
                (*r, *g, *b) = (vr, vg, vb);
            }
        }
    }

    /// One output pixel, normalized, or `None` if its 2×2 neighbourhood is not in `frame`
    /// (never for a table applied to the frame size it was built for).
    #[inline(always)]
    fn pixel(&self, tap: &Tap, frame: &[u8], row: usize) -> Option<[f32; 3]> {
        let o = tap.offset as usize;
        let (top, bot) = (frame.get(o..o + 6)?, frame.get(o + row..o + row + 6)?);
        let [w0, w1, w2, w3] = tap.w;
        let px = |c: usize| {
            w0 * f32::from(top[c])
                + w1 * f32::from(top[c + 3])
                + w2 * f32::from(bot[c])
                + w3 * f32::from(bot[c + 3])
        };
        // Plain multiply-add: `mul_add` is a slow libm call without the FMA feature.
        Some([0, 1, 2].map(|c| px(c) * self.scale[c] + self.bias[c]))
    }

    /// The same loop with the three channels of a pixel in one SSE2 register: each of the four
    /// neighbours is one 8-byte load widened to `f32 × 4` (R, G, B, next byte), weighted and
    /// summed in the portable loop's order, so the results are **bit-identical** to it
    /// (`tests/remap.rs` checks). Two prefetches per pixel fetch the source lines
    /// [`PREFETCH_TAPS`] pixels ahead: the 2.6 MB of a 1920×1440 frame that one pass touches
    /// come from memory, and without them the loop waits on it for about a third of its time.
    /// Measured with `gravcal bench` (gravcal-host/BACKBONE.md).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "sse2")]
    fn apply_sse2(&self, frame: &[u8], row: usize, out: &mut [f32]) {
        use std::arch::x86_64::{
            __m128, _MM_HINT_T0, _mm_add_ps, _mm_cvtepi32_ps, _mm_cvtsi64_si128, _mm_cvtss_f32,
            _mm_mul_ps, _mm_prefetch, _mm_setr_ps, _mm_setzero_si128, _mm_shuffle_ps,
            _mm_srli_si128, _mm_unpacklo_epi8, _mm_unpacklo_epi16,
        };
        let plane = self.taps.len();
        let (r_out, rest) = out.split_at_mut(plane);
        let (g_out, b_out) = rest.split_at_mut(plane);
        let [sr, sg, sb] = self.scale;
        let [br, bg, bb] = self.bias;
        let scale = _mm_setr_ps(sr, sg, sb, 0.0);
        let bias = _mm_setr_ps(br, bg, bb, 0.0);
        let zero = _mm_setzero_si128();
        // 8 bytes at `s`: pixels k and k + 1 as f32 × 4 each (R, G, B and one byte beyond).
        let load = |s: &[u8]| -> (__m128, __m128) {
            let bytes: [u8; 8] = s[..8].try_into().expect("8 bytes");
            let u16s = _mm_unpacklo_epi8(_mm_cvtsi64_si128(i64::from_le_bytes(bytes)), zero);
            let first = _mm_cvtepi32_ps(_mm_unpacklo_epi16(u16s, zero));
            let second = _mm_cvtepi32_ps(_mm_unpacklo_epi16(_mm_srli_si128::<6>(u16s), zero));
            (first, second)
        };
        let outs = r_out.iter_mut().zip(g_out.iter_mut()).zip(b_out.iter_mut());
        for (i, (tap, ((r, g), b))) in self.taps.iter().zip(outs).enumerate() {
            if let Some(ahead) = self.taps.get(i + PREFETCH_TAPS) {
                let o = ahead.offset as usize;
                if let (Some(t), Some(u)) = (frame.get(o..), frame.get(o + row..)) {
                    _mm_prefetch::<_MM_HINT_T0>(t.as_ptr().cast());
                    _mm_prefetch::<_MM_HINT_T0>(u.as_ptr().cast());
                }
            }
            let o = tap.offset as usize;
            let (Some(top), Some(bot)) = (frame.get(o..o + 8), frame.get(o + row..o + row + 8))
            else {
                // The last pixels of the frame have no 2 bytes beyond them.
                if let Some([vr, vg, vb]) = self.pixel(tap, frame, row) {
                    (*r, *g, *b) = (vr, vg, vb);
                }
                continue;
            };
            let ((t0, t1), (b0, b1)) = (load(top), load(bot));
            let w = _mm_setr_ps(tap.w[0], tap.w[1], tap.w[2], tap.w[3]);
            let acc = _mm_add_ps(
                _mm_add_ps(
                    _mm_add_ps(
                        _mm_mul_ps(_mm_shuffle_ps::<0x00>(w, w), t0),
                        _mm_mul_ps(_mm_shuffle_ps::<0x55>(w, w), t1),
                    ),
                    _mm_mul_ps(_mm_shuffle_ps::<0xAA>(w, w), b0),
                ),
                _mm_mul_ps(_mm_shuffle_ps::<0xFF>(w, w), b1),
            );
            let v = _mm_add_ps(_mm_mul_ps(acc, scale), bias);
            *r = _mm_cvtss_f32(v);
            *g = _mm_cvtss_f32(_mm_shuffle_ps::<0x55>(v, v));
            *b = _mm_cvtss_f32(_mm_shuffle_ps::<0xAA>(v, v));
        }
    }

    /// [`RemapTable::apply`] into a new vector.
    pub fn apply_to_vec(
        &self,
        frame: &[u8],
        width: usize,
        height: usize,
    ) -> Result<Vec<f32>, RemapError> {
        let mut out = vec![0.0; self.output_len()];
        self.apply(frame, width, height, &mut out)?;
        Ok(out)
    }
}

/// The direct per-pixel reprojection the table precomputes (slow; for tests): project each
/// output ray, sample bilinearly in f64, normalize.
pub fn remap_direct(
    src: &Camera,
    spec: &TargetSpec,
    norm: &Normalization,
    frame: &[u8],
) -> Result<Vec<f32>, RemapError> {
    let target = TargetPinhole::for_source(src, spec)?;
    let (w, h) = (src.width, src.height);
    if frame.len() != w * h * 3 {
        return Err(RemapError::BufferLength {
            found: frame.len(),
            expected: w * h * 3,
        });
    }
    let plane = spec.width * spec.height;
    let mut out = vec![0.0f32; 3 * plane];
    let at = |x: usize, y: usize, c: usize| f64::from(frame[(y * w + x) * 3 + c]);
    for v in 0..spec.height {
        for u in 0..spec.width {
            for c in 0..3 {
                let val = match source_point(src, &target, u, v) {
                    None => 0.0,
                    Some((x, y)) => {
                        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
                        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
                        let (ax, ay) = (x - x0 as f64, y - y0 as f64);
                        (1.0 - ay) * ((1.0 - ax) * at(x0, y0, c) + ax * at(x1, y0, c))
                            + ay * ((1.0 - ax) * at(x0, y1, c) + ax * at(x1, y1, c))
                    }
                };
                out[c * plane + v * spec.width + u] =
                    ((val - f64::from(norm.mean[c])) / f64::from(norm.std[c])) as f32;
            }
        }
    }
    Ok(out)
}
