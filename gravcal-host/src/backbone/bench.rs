//! Latency measurement for `gravcal bench`: the remap of a 1920×1440 frame to 224×224, the
//! backbone per image at batch 1 and 8, with 1 and 2 threads, and the vanishing-point
//! refinement of one 448×448 view of a procedural room.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use super::camera::{Camera, Distortion};
use super::manifest::Manifest;
use super::remap::{Normalization, RemapError, RemapTable, TargetSpec};
use super::runtime::{Backbone, BackboneError, RuntimeOptions};

/// min / median / max of a set of timings, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    pub min: f64,
    pub median: f64,
    pub max: f64,
}

impl Stats {
    /// Statistics of `samples` (ms); zeros for an empty set.
    pub fn of(samples: &mut [f64]) -> Stats {
        if samples.is_empty() {
            return Stats {
                min: 0.0,
                median: 0.0,
                max: 0.0,
            };
        }
        samples.sort_by(f64::total_cmp);
        let n = samples.len();
        let median = if n % 2 == 1 {
            samples[n / 2]
        } else {
            (samples[n / 2 - 1] + samples[n / 2]) / 2.0
        };
        Stats {
            min: samples[0],
            median,
            max: samples[n - 1],
        }
    }
}

/// What `gravcal bench --json` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchReport {
    pub remap_ms: Stats,
    /// `batch{B}_threads{T}` → per-image milliseconds.
    pub backbone_ms: BTreeMap<String, Stats>,
    /// The vanishing-point refinement of one view ([`bench_vp_refinement`]), one thread.
    pub vp_refinement_ms: Stats,
    /// Line segments of that view, and whether the refinement answered on it.
    pub vp_refinement_segments: usize,
    pub vp_refinement_answered: bool,
}

/// Why the benchmark failed.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Remap(#[from] RemapError),
    #[error(transparent)]
    Backbone(#[from] BackboneError),
}

/// A deterministic pseudo-random RGB8 frame (xorshift64*, fixed seed).
pub fn synthetic_frame(width: usize, height: usize, seed: u64) -> Vec<u8> {
    let mut s = seed.max(1);
    (0..width * height * 3)
        .map(|_| {
            s ^= s >> 12;
            s ^= s << 25;
            s ^= s >> 27;
            (s.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 56) as u8
        })
        .collect()
}

/// An iPhone-like 1920×1440 camera with mild radial-tangential distortion.
pub fn bench_camera() -> Camera {
    Camera {
        width: 1920,
        height: 1440,
        fx: 1590.0,
        fy: 1590.0,
        cx: 959.5,
        cy: 719.5,
        distortion: Distortion::RadTan {
            k1: -0.05,
            k2: 0.01,
            p1: 1e-4,
            p2: -1e-4,
            k3: 0.0,
        },
    }
}

/// Times the remap of a 1920×1440 frame, `iters` runs after one warm-up.
pub fn bench_remap(norm: &Normalization, iters: usize) -> Result<Stats, BenchError> {
    let cam = bench_camera();
    let table = RemapTable::new(&cam, &TargetSpec::default(), norm)?;
    let frame = synthetic_frame(cam.width, cam.height, 7);
    let mut out = vec![0.0; table.output_len()];
    table.apply(&frame, cam.width, cam.height, &mut out)?;
    let mut t = Vec::with_capacity(iters);
    for _ in 0..iters {
        let start = Instant::now();
        table.apply(&frame, cam.width, cam.height, &mut out)?;
        t.push(start.elapsed().as_secs_f64() * 1e3);
    }
    Ok(Stats::of(&mut t))
}

/// Times the backbone per image at `options`, `iters` runs after one warm-up.
pub fn bench_backbone(
    path: &Path,
    manifest: &Manifest,
    options: RuntimeOptions,
    iters: usize,
) -> Result<Stats, BenchError> {
    let bb = Backbone::load_with_manifest(path, manifest.clone(), options)?;
    let input: Vec<f32> = synthetic_frame(bb.input_len(), 1, 11)
        .into_iter()
        .take(bb.input_len())
        .map(|b| (f32::from(b) - 127.0) / 128.0)
        .collect();
    bb.run(&input)?;
    let mut t = Vec::with_capacity(iters);
    for _ in 0..iters {
        let start = Instant::now();
        bb.run(&input)?;
        t.push(start.elapsed().as_secs_f64() * 1e3 / options.batch as f64);
    }
    Ok(Stats::of(&mut t))
}

/// Times the vanishing-point refinement ([`crate::vp_refinement`]) on one 448×448 view of
/// procedural room 0 of seed 1 (`gravcal procedural-scenes`), rendered rolled 8° and pitched
/// 12°, guided 5° off the truth: LSD segments, then RANSAC and the MAP fit, `iters` runs after
/// one warm-up. Also returns the view's segment count and whether it answered.
pub fn bench_vp_refinement(iters: usize) -> (Stats, usize, bool) {
    use crate::vp_estimator::{Pinhole, VpSettings, detect_segments, grey_of};
    use crate::vp_refinement::{RefineSettings, refine_with_guide};
    use gravcal_nostd::nalgebra::{UnitQuaternion, Vector3};
    let pano = crate::procedural_scene::Room::generate(1, 0).render(1024, "bench-room".into());
    let n = crate::evaluate::VP_VIEW;
    let f = (n as f64 / 2.0) / 35f64.to_radians().tan();
    let c = (n as f64 - 1.0) / 2.0;
    let (Ok(cam), Ok(pin)) = (
        Camera::new(n, n, f, f, c, c, Distortion::None),
        Pinhole::new(f, f, c, c),
    ) else {
        return (Stats::of(&mut []), 0, false);
    };
    let mut rng = gravcal_nostd::sim::SimRng::new(1, 0x6265);
    let table = crate::render::RayTable::new(&cam, 1, &mut rng);
    let settings = crate::render::RenderSettings {
        blur_steps: 1,
        ..Default::default()
    };
    let vp = VpSettings::default();
    // Of eight yaws, the view with the most segments; pitched up 12° and rolled 8°
    // (CV camera → Z-up world).
    let (q, gray) = (0..8)
        .map(|k| {
            let level = crate::panorama_level::view_orientation(45.0 * k as f64, 12.0);
            let q = level * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 8f64.to_radians());
            let img =
                crate::render::render(&pano, &table, &q, &Vector3::zeros(), &settings, &mut rng);
            (q, grey_of(&img))
        })
        .max_by_key(|(_, g)| detect_segments(g, &vp).len())
        .expect("eight views");
    // Gravity in the output frame (X right, Y forward, Z up).
    let truth = crate::labels::gravity_label(&q);
    let guide = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 5f64.to_radians()) * truth;
    let rs = RefineSettings::default();
    let run = || {
        let segs = detect_segments(&gray, &vp);
        let r = refine_with_guide(&segs, &pin, &guide, &rs, 1);
        (segs.len(), r.is_ok())
    };
    let (segments, answered) = run();
    let mut t = Vec::with_capacity(iters);
    for _ in 0..iters {
        let start = Instant::now();
        std::hint::black_box(run());
        t.push(start.elapsed().as_secs_f64() * 1e3);
    }
    (Stats::of(&mut t), segments, answered)
}

/// The whole `gravcal bench` measurement.
pub fn run_bench(
    path: &Path,
    manifest: &Manifest,
    remap_iters: usize,
    backbone_iters: usize,
    layout: RuntimeOptions,
) -> Result<BenchReport, BenchError> {
    let remap_ms = bench_remap(&Normalization::from_manifest(manifest), remap_iters)?;
    let mut backbone_ms = BTreeMap::new();
    for batch in [1, 8] {
        for threads in [1, 2] {
            let iters = if batch == 1 {
                backbone_iters
            } else {
                backbone_iters.div_ceil(4).max(2)
            };
            let options = RuntimeOptions {
                batch,
                threads,
                ..layout
            };
            let s = bench_backbone(path, manifest, options, iters)?;
            backbone_ms.insert(format!("batch{batch}_threads{threads}"), s);
        }
    }
    let (vp_refinement_ms, vp_refinement_segments, vp_refinement_answered) =
        bench_vp_refinement(backbone_iters);
    Ok(BenchReport {
        remap_ms,
        backbone_ms,
        vp_refinement_ms,
        vp_refinement_segments,
        vp_refinement_answered,
    })
}

impl BenchReport {
    /// A plain-text table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{:<42} {:>9} {:>9} {:>9}\n",
            "stage (ms per image)", "min", "median", "max"
        );
        let mut line = |name: &str, st: &Stats| {
            s.push_str(&format!(
                "{name:<42} {:>9.3} {:>9.3} {:>9.3}\n",
                st.min, st.median, st.max
            ));
        };
        line(
            &format!("remap 1920x1440 -> 224x224 ({})", super::remap::KERNEL),
            &self.remap_ms,
        );
        for (k, v) in &self.backbone_ms {
            line(&format!("backbone {k}"), v);
        }
        line(
            &format!(
                "VP refinement 448x448 ({} segs, {})",
                self.vp_refinement_segments,
                if self.vp_refinement_answered {
                    "answered"
                } else {
                    "no answer"
                }
            ),
            &self.vp_refinement_ms,
        );
        s
    }
}

/// Time spent in one kind of tract operator during a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OpTime {
    /// tract's operator name after optimization (e.g. `Optimized*`, `DepthWise`).
    pub op: String,
    /// Nodes of that kind in the plan.
    pub nodes: usize,
    /// Milliseconds per run (per batch, not per image), median over runs.
    pub ms: f64,
}

/// Per-operator time of the optimized plan: each node's evaluation timed, summed by
/// operator name, the median over `iters` runs. Sorted by time, largest first.
pub fn profile_ops(
    path: &Path,
    manifest: &Manifest,
    options: RuntimeOptions,
    iters: usize,
) -> Result<Vec<OpTime>, BenchError> {
    use tract_onnx::prelude::*;
    use tract_onnx::tract_core::plan::eval;

    let bb = Backbone::load_with_manifest(path, manifest.clone(), options)?;
    let input: Vec<f32> = synthetic_frame(bb.input_len(), 1, 11)
        .into_iter()
        .take(bb.input_len())
        .map(|b| (f32::from(b) - 127.0) / 128.0)
        .collect();
    let run_err = |e: TractError| BenchError::Backbone(BackboneError::Run(format!("{e:#}")));
    let tensor = Tensor::from_shape(
        &[
            options.batch,
            3,
            manifest.input_height,
            manifest.input_width,
        ],
        &input,
    )
    .map_err(run_err)?;
    let mut state = bb.plan().spawn().map_err(run_err)?;
    let mut per_run: BTreeMap<String, (usize, Vec<f64>)> = BTreeMap::new();
    for it in 0..=iters {
        let mut this: BTreeMap<String, (usize, f64)> = BTreeMap::new();
        state
            .run_plan_with_eval(
                tvec!(tensor.clone().into_tvalue()),
                |ctx, st, node, inputs| {
                    let start = Instant::now();
                    let r = eval(ctx, st, node, inputs);
                    let e = this.entry(node.op().name().to_string()).or_default();
                    e.0 += 1;
                    e.1 += start.elapsed().as_secs_f64() * 1e3;
                    r
                },
            )
            .map_err(run_err)?;
        if it == 0 {
            continue; // warm-up
        }
        for (op, (n, ms)) in this {
            let e = per_run.entry(op).or_default();
            e.0 = n;
            e.1.push(ms);
        }
    }
    let mut out: Vec<OpTime> = per_run
        .into_iter()
        .map(|(op, (nodes, mut t))| OpTime {
            op,
            nodes,
            ms: Stats::of(&mut t).median,
        })
        .collect();
    out.sort_by(|a, b| b.ms.total_cmp(&a.ms));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_are_min_median_max() {
        let s = Stats::of(&mut [3.0, 1.0, 2.0, 10.0]);
        assert_eq!((s.min, s.median, s.max), (1.0, 2.5, 10.0));
    }

    #[test]
    fn table_names_the_remap_kernel_and_every_backbone_setting() {
        let st = Stats::of(&mut [1.0, 2.0, 3.0]);
        let report = BenchReport {
            remap_ms: st,
            backbone_ms: BTreeMap::from([("batch1_threads1".to_string(), st)]),
            vp_refinement_ms: st,
            vp_refinement_segments: 120,
            vp_refinement_answered: true,
        };
        let t = report.table();
        let kernel = if cfg!(target_arch = "x86_64") {
            "sse2"
        } else {
            "portable"
        };
        assert!(
            t.contains(&format!("remap 1920x1440 -> 224x224 ({kernel})")),
            "{t}"
        );
        assert!(t.contains("backbone batch1_threads1"), "{t}");
        assert!(
            t.contains("VP refinement 448x448 (120 segs, answered)"),
            "{t}"
        );
        assert_eq!(t.lines().count(), 4, "{t}");
    }

    #[test]
    fn the_vp_refinement_bench_answers_on_its_room() {
        let (st, segments, answered) = bench_vp_refinement(1);
        assert!(
            answered && segments >= 20,
            "{segments} segments, answered {answered}"
        );
        assert!(st.min > 0.0 && st.max.is_finite());
    }

    #[test]
    fn synthetic_frame_is_deterministic() {
        assert_eq!(synthetic_frame(4, 4, 3), synthetic_frame(4, 4, 3));
        assert_ne!(synthetic_frame(4, 4, 3), synthetic_frame(4, 4, 4));
    }
}
