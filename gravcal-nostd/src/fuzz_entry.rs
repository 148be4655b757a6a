//! Bodies of the `cargo fuzz` targets that exercise this crate (`fuzz/fuzz_targets/`), here so
//! that the stable test suite can replay the committed corpora through the same code
//! (`gravcal-host/tests/fuzz_corpus.rs`). Each function takes the fuzzer's bytes, never
//! panics on its own, and `assert!`s the crate's guarantees: a panic is a finding.
//!
//! No allocation: buffers are on the stack (a few tens of kB), as on the firmware.

use crate::blob::{HeadsBlob, LayerData, LayerId, MAX_FEATURES, MAX_HIDDEN};
use crate::fusion;
use crate::geometry::{Vec3, try_normalize};
use crate::heads::{self, DELTA_MAX_RAD, Features, Scratch};
use crate::mahony::{Mahony, MahonySettings};

/// Unit-norm tolerance of the asserted outputs (f32 rounding, after many renormalisations).
const UNIT_TOL: f32 = 1e-4;

/// A cursor over fuzzer bytes; reads past the end give zeros.
struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn u8(&mut self) -> u8 {
        match self.0.split_first() {
            Some((&b, rest)) => {
                self.0 = rest;
                b
            }
            None => 0,
        }
    }
    fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
    /// A raw little-endian f32: any bit pattern (NaN, inf, subnormal, huge).
    fn f32_raw(&mut self) -> f32 {
        f32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()])
    }
    /// A "plausible" f32 from an i16: `v / 1000 · scale`, so the fuzzer reaches the accepted
    /// paths as easily as the rejections.
    fn f32_small(&mut self, scale: f32) -> f32 {
        i16::from_le_bytes([self.u8(), self.u8()]) as f32 / 1000.0 * scale
    }
}

fn assert_unit(v: &Vec3, what: &str) {
    assert!(
        v.iter().all(|c| c.is_finite()) && (v.norm() - 1.0).abs() < UNIT_TOL,
        "{what} is not a finite unit vector: {v:?}"
    );
}

/// Fuzz target `blob`: parses `data` as a heads blob and, if it is valid, runs the heads and
/// the fusion on fuzzed features and prior.
///
/// Layout of `data`: a flags byte (bit 0: recompute the CRC so the semantic checks are reached;
/// bit 1: int8 features; bit 2: int8 features at the image head's own input scale), the prior
/// as 3 raw f32, a `u16` length `L` and `L` bytes of features (f32 or i8, repeated to `C`), then
/// the blob. With the CRC recomputed the blob is copied into a 64 kB stack buffer (longer
/// blobs are parsed as they are).
pub fn blob(data: &[u8]) {
    let mut b = Bytes(data);
    let flags = b.u8();
    let prior = Vec3::new(b.f32_raw(), b.f32_raw(), b.f32_raw());
    let feat_len = u16::from_le_bytes([b.u8(), b.u8()]) as usize;
    let rest = b.0;
    let (feat, blob_bytes) = rest.split_at(feat_len.min(rest.len()));

    let mut fixed = [0u8; 65536];
    let blob_bytes: &[u8] = if flags & 1 != 0 && blob_bytes.len() >= 4 && blob_bytes.len() <= 65536
    {
        let n = blob_bytes.len();
        let buf = &mut fixed[..n];
        buf.copy_from_slice(blob_bytes);
        let crc = crate::crc32::crc32(&buf[..n - 4]);
        buf[n - 4..].copy_from_slice(&crc.to_le_bytes());
        buf
    } else {
        blob_bytes
    };

    let Ok(parsed) = HeadsBlob::parse(blob_bytes) else {
        return;
    };
    // What validation guarantees about the views.
    let dims = parsed.dims();
    assert!(dims.check().is_ok());
    assert_eq!(blob_bytes.len(), dims.blob_len(parsed.precision()));
    for id in crate::blob::LAYERS {
        let l = parsed.layer(id);
        assert_eq!((l.inputs, l.outputs), dims.shape(id));
        match l.data {
            LayerData::F32 { weights, bias } => {
                assert_eq!(weights.len(), 4 * l.inputs * l.outputs);
                assert_eq!(bias.len(), 4 * l.outputs);
            }
            LayerData::Int8 {
                input_scale,
                weight_scales,
                bias,
                weights,
            } => {
                assert!(input_scale.is_finite() && input_scale > 0.0);
                assert_eq!(weight_scales.len(), 4 * l.outputs);
                assert_eq!(bias.len(), 4 * l.outputs);
                assert_eq!(weights.len(), l.inputs * l.outputs);
            }
        }
    }

    let c = dims.features;
    let mut f32_feats = [0f32; MAX_FEATURES];
    let mut i8_feats = [0i8; MAX_FEATURES];
    let features = if flags & 2 == 0 {
        let vals: &[u8] = &feat[..feat.len() / 4 * 4];
        for (i, f) in f32_feats[..c].iter_mut().enumerate() {
            if !vals.is_empty() {
                let j = 4 * (i % (vals.len() / 4));
                *f = f32::from_le_bytes([vals[j], vals[j + 1], vals[j + 2], vals[j + 3]]);
            }
        }
        Features::F32(&f32_feats[..c])
    } else {
        for (i, q) in i8_feats[..c].iter_mut().enumerate() {
            if !feat.is_empty() {
                *q = feat[i % feat.len()] as i8;
            }
        }
        let scale = match parsed.layer(LayerId::Img1).data {
            LayerData::Int8 { input_scale, .. } if flags & 4 != 0 => input_scale,
            _ => 0.05,
        };
        Features::Int8 {
            values: &i8_feats[..c],
            scale,
        }
    };

    let Some(g_prior) = try_normalize(&prior) else {
        return;
    };
    let mut scratch = Scratch::<MAX_FEATURES, MAX_HIDDEN>::new();
    if let Ok(h) = heads::infer(&parsed, &g_prior, features, &mut scratch) {
        assert!(h.delta_x_rad.is_finite() && h.delta_x_rad.abs() <= DELTA_MAX_RAD);
        assert!(h.delta_y_rad.is_finite() && h.delta_y_rad.abs() <= DELTA_MAX_RAD);
        assert!((0.0..=1.0).contains(&h.tau), "tau {}", h.tau);
        assert_unit(&h.g_img, "g_img");
    }
    if let Ok(f) = fusion::estimate(&parsed, &g_prior, features, &mut scratch) {
        assert!((0.0..=1.0).contains(&f.tau), "tau {}", f.tau);
        assert_unit(&f.g_cam, "g_cam");
        assert_unit(&f.g_corr, "g_corr");
        assert_unit(&f.g_img, "g_img");
    }
}

/// Settings from 13 raw f32 (any value: the filter must refuse bad ones, not break on them).
fn settings(b: &mut Bytes<'_>) -> MahonySettings {
    MahonySettings {
        kp: b.f32_raw(),
        ki: b.f32_raw(),
        accel_rejection_deg: b.f32_raw(),
        rejection_lpf_s: b.f32_raw(),
        recovery_timeout_s: b.f32_raw(),
        init_period_s: b.f32_raw(),
        init_kp: b.f32_raw(),
        gravity_m_s2: b.f32_raw(),
        max_gyro_rad_s: b.f32_raw(),
        max_accel_m_s2: b.f32_raw(),
        min_accel_m_s2: b.f32_raw(),
        max_dt_s: b.f32_raw(),
        max_bias_rad_s: b.f32_raw(),
    }
}

fn assert_state(f: &Mahony) {
    let q = f.quaternion();
    let qv = [q.w, q.i, q.j, q.k];
    let n = crate::math::sqrtf(qv.iter().map(|v| v * v).sum::<f32>());
    assert!(
        qv.iter().all(|v| v.is_finite()) && (n - 1.0).abs() < UNIT_TOL,
        "state quaternion {qv:?} is not a finite unit quaternion"
    );
    assert!(
        f.gyro_bias().iter().all(|v| v.is_finite()),
        "bias {:?} not finite",
        f.gyro_bias()
    );
}

/// Fuzz target `mahony`: a filter fed an arbitrary sequence of updates, gyro-only updates,
/// state resets and `set_state` calls, with default or arbitrary settings.
///
/// After every call, whatever it returned: the state quaternion is finite and unit and the
/// bias finite. After an accepted sample the gravity output is a finite unit vector; after a
/// rejected one the state is exactly what it was.
///
/// Layout of `data`: a byte (odd: settings from 13 raw f32 follow; even: defaults), then
/// operations of one opcode byte each (low 2 bits: update, gyro-only update, `set_state`,
/// reset; bit 2: operands as raw f32 bits instead of plausible `i16 / 1000` values).
pub fn mahony(data: &[u8]) {
    let mut b = Bytes(data);
    let s = if b.u8() & 1 != 0 {
        settings(&mut b)
    } else {
        MahonySettings::default()
    };
    let mut f = Mahony::new(s);
    let mut ops = 0;
    while !b.is_empty() && ops < 4096 {
        ops += 1;
        let op = b.u8();
        let raw = op & 4 != 0;
        let v3 = |b: &mut Bytes<'_>, scale: f32| {
            if raw {
                Vec3::new(b.f32_raw(), b.f32_raw(), b.f32_raw())
            } else {
                Vec3::new(b.f32_small(scale), b.f32_small(scale), b.f32_small(scale))
            }
        };
        let before = (f.quaternion(), f.gyro_bias(), f.is_initialised());
        let result = match op & 3 {
            0 => {
                let g = v3(&mut b, 1.0);
                let a = v3(&mut b, 1.0);
                let dt = if raw { b.f32_raw() } else { b.f32_small(0.05) };
                Some(f.update(&g, &a, dt))
            }
            1 => {
                let g = v3(&mut b, 1.0);
                let dt = if raw { b.f32_raw() } else { b.f32_small(0.05) };
                Some(f.update_gyro_only(&g, dt))
            }
            2 => {
                let (w, v) = if raw {
                    (b.f32_raw(), v3(&mut b, 1.0))
                } else {
                    (b.f32_small(1.0), v3(&mut b, 1.0))
                };
                let bias = v3(&mut b, 0.1);
                let q = nalgebra::UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
                    w, v.x, v.y, v.z,
                ));
                if f.set_state(&q, &bias).is_err() {
                    assert_eq!(before, (f.quaternion(), f.gyro_bias(), f.is_initialised()));
                }
                None
            }
            _ => {
                f.reset();
                None
            }
        };
        assert_state(&f);
        match result {
            Some(Ok(out)) => {
                assert_unit(&out.g_body(), "g_body");
                let q = out.q_body_to_world;
                assert!((q.norm() - 1.0).abs() < UNIT_TOL, "output quaternion {q:?}");
                assert_unit(&crate::geometry::up_in_body(&q), "up");
            }
            Some(Err(_)) => {
                assert_eq!(
                    before,
                    (f.quaternion(), f.gyro_bias(), f.is_initialised()),
                    "a rejected sample changed the state"
                );
            }
            None => {}
        }
    }
}
