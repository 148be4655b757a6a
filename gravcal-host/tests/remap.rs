//! The fused undistort + resize + normalize remap and the image/camera input checks.
//! No downloaded assets needed.

use gravcal_host::backbone::camera::{Camera, CameraError, Distortion};
use gravcal_host::backbone::image_input::{ImageInputError, load_rgb8};
use gravcal_host::backbone::remap::{
    Aspect, Normalization, RemapError, RemapTable, TargetPinhole, TargetSpec, remap_direct,
    source_point,
};

const IDENTITY: Normalization = Normalization {
    mean: [0.0; 3],
    std: [1.0; 3],
};

fn euroc() -> Camera {
    Camera::new(
        752,
        480,
        458.654,
        457.296,
        367.215,
        248.375,
        Distortion::RadTan {
            k1: -0.28340811,
            k2: 0.07395907,
            p1: 0.00019359,
            p2: 1.76187114e-05,
            k3: 0.0,
        },
    )
    .unwrap()
}

fn tumvi() -> Camera {
    Camera::new(
        512,
        512,
        190.97847715128717,
        190.9733070521226,
        254.93170605935475,
        256.8974428996504,
        Distortion::Equidistant {
            k1: 0.0034823894022493434,
            k2: 0.0007150348452162257,
            k3: -0.0020532361418706202,
            k4: 0.00020293673591811182,
        },
    )
    .unwrap()
}

/// Checker size on the plane z = 1 (normalized image coordinates).
const CHECKER: f64 = 0.15;

/// A soft checkerboard on the plane z = 1 in front of the camera; its edges are the lines
/// X = k·s and Y = k·s, where the product of sines crosses zero.
fn checker_value(x: f64, y: f64) -> f64 {
    let pi = std::f64::consts::PI;
    127.5 + 127.5 * (2.0 * (pi * x / CHECKER).sin() * (pi * y / CHECKER).sin()).tanh()
}

/// Renders the checkerboard as `cam` sees it (all three channels equal).
fn render(cam: &Camera) -> Vec<u8> {
    let mut frame = vec![0u8; cam.width * cam.height * 3];
    for v in 0..cam.height {
        for u in 0..cam.width {
            let r = cam.unproject(u as f64, v as f64).unwrap();
            let val = if r[2] > 1e-6 {
                checker_value(r[0] / r[2], r[1] / r[2])
            } else {
                0.0
            };
            let b = val.round().clamp(0.0, 255.0) as u8;
            frame[(v * cam.width + u) * 3..][..3].fill(b);
        }
    }
    frame
}

/// Vertical checker edges in the undistorted output must be straight vertical lines at
/// u = cx + fx·k·s: measure the crossings row by row.
fn assert_straight_edges(cam: &Camera) {
    let spec = TargetSpec::default();
    let table = RemapTable::new(cam, &spec, &IDENTITY).unwrap();
    let t = *table.target();
    let frame = render(cam);
    let out = table.apply_to_vec(&frame, cam.width, cam.height).unwrap();
    let (w, h) = (spec.width, spec.height);
    let red = &out[..w * h];
    let mut worst: f64 = 0.0;
    let mut crossings = 0;
    for v in 0..h {
        let y = (v as f64 - t.cy) / t.fy;
        // Rows near a horizontal edge have no contrast across the vertical ones.
        if ((std::f64::consts::PI * y / CHECKER).sin()).abs() < 0.5 {
            continue;
        }
        for u in 0..w - 1 {
            let (a, b) = (
                red[v * w + u] as f64 - 127.5,
                red[v * w + u + 1] as f64 - 127.5,
            );
            if a == 0.0 || a.signum() == b.signum() {
                continue;
            }
            // Both samples must be real image (not the black outside).
            if source_point(cam, &t, u, v).is_none() || source_point(cam, &t, u + 1, v).is_none() {
                continue;
            }
            let measured = u as f64 + a / (a - b);
            let x = (measured - t.cx) / t.fx;
            let k = (x / CHECKER).round();
            let expected = t.cx + t.fx * k * CHECKER;
            worst = worst.max((measured - expected).abs());
            crossings += 1;
        }
    }
    eprintln!("{crossings} edge crossings, worst deviation from the straight line {worst:.3} px");
    assert!(crossings > 500, "too few edge crossings: {crossings}");
    assert!(worst <= 0.5, "edges deviate by {worst} px");
}

#[test]
fn radtan_checkerboard_edges_are_straight() {
    assert_straight_edges(&euroc());
}

#[test]
fn fisheye_checkerboard_edges_are_straight() {
    assert_straight_edges(&tumvi());
}

#[test]
fn table_equals_direct_reprojection() {
    let norm = Normalization {
        mean: [127.0, 120.0, 110.0],
        std: [128.0, 60.0, 50.0],
    };
    for cam in [euroc(), tumvi()] {
        let mut frame = render(&cam);
        // Make the channels differ.
        for (i, b) in frame.iter_mut().enumerate() {
            *b = b.wrapping_add((i % 3 * 40 + i % 7) as u8);
        }
        for aspect in [Aspect::CenterCrop, Aspect::Stretch] {
            let spec = TargetSpec {
                aspect,
                ..TargetSpec::default()
            };
            let table = RemapTable::new(&cam, &spec, &norm).unwrap();
            let fast = table.apply_to_vec(&frame, cam.width, cam.height).unwrap();
            let slow = remap_direct(&cam, &spec, &norm, &frame).unwrap();
            let diff = fast
                .iter()
                .zip(&slow)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(
                diff < 1e-4,
                "{aspect:?}: table differs from direct by {diff}"
            );
        }
    }
}

#[test]
fn sse2_kernel_equals_the_portable_loop_bit_for_bit() {
    // Stretch over a whole pinhole frame reaches the last row and column, where the SSE2
    // kernel's 8-byte loads would overrun and it falls back to the portable pixel.
    let norm = Normalization {
        mean: [127.0, 120.0, 110.0],
        std: [128.0, 60.0, 50.0],
    };
    let pinhole = Camera::new(640, 480, 500.0, 500.0, 319.5, 239.5, Distortion::None).unwrap();
    for cam in [euroc(), tumvi(), pinhole] {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let frame: Vec<u8> = (0..cam.width * cam.height * 3)
            .map(|_| {
                seed = seed
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                (seed >> 56) as u8
            })
            .collect();
        for aspect in [Aspect::CenterCrop, Aspect::Stretch] {
            let spec = TargetSpec {
                aspect,
                ..TargetSpec::default()
            };
            let table = RemapTable::new(&cam, &spec, &norm).unwrap();
            let fast = table.apply_to_vec(&frame, cam.width, cam.height).unwrap();
            let mut slow = vec![f32::NAN; table.output_len()];
            table
                .apply_portable(&frame, cam.width, cam.height, &mut slow)
                .unwrap();
            let differ = fast
                .iter()
                .zip(&slow)
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count();
            assert_eq!(differ, 0, "{aspect:?} {}×{}", cam.width, cam.height);
        }
    }
}

#[test]
fn remap_keeps_camera_orientation() {
    // The target camera only removes distortion: a direction seen by the target at pixel
    // (u, v) is sampled where the source camera sees the same direction. So gravity in
    // the camera frame is the same vector before and after the remap.
    let cam = euroc();
    let t = TargetPinhole::for_source(&cam, &TargetSpec::default()).unwrap();
    for (u, v) in [(0usize, 0usize), (111, 111), (200, 30), (223, 223)] {
        let ray = t.ray(u as f64, v as f64);
        let direct = cam.project(ray).unwrap();
        if let Some(sampled) = source_point(&cam, &t, u, v) {
            assert!((sampled.0 - direct.0).abs() < 1e-9 && (sampled.1 - direct.1).abs() < 1e-9);
        }
    }
    // The optical axis stays the optical axis.
    let axis = t.ray(t.cx, t.cy);
    assert_eq!(axis, [0.0, 0.0, 1.0]);
}

#[test]
fn center_crop_of_a_photo_spans_its_height() {
    let cam = Camera::for_photo(1920, 1440).unwrap();
    let t = TargetPinhole::for_source(&cam, &TargetSpec::default()).unwrap();
    assert_eq!(t.fx, t.fy);
    let top = source_point(&cam, &t, 112, 0).unwrap();
    let bottom = source_point(&cam, &t, 112, 223).unwrap();
    let left = source_point(&cam, &t, 0, 112).unwrap();
    // Output pixel centres span 223/224 of the crop's height.
    assert!(top.1 < 5.0 && bottom.1 > 1434.0, "{top:?} {bottom:?}");
    assert!((left.0 - 240.0).abs() < 6.0, "{left:?}");
    let stretch = TargetPinhole::for_source(
        &cam,
        &TargetSpec {
            aspect: Aspect::Stretch,
            ..TargetSpec::default()
        },
    )
    .unwrap();
    let left = source_point(&cam, &stretch, 0, 112).unwrap();
    assert!(left.0 < 5.0, "{left:?}");
}

#[test]
fn wrong_frames_are_errors() {
    let cam = euroc();
    let table = RemapTable::new(&cam, &TargetSpec::default(), &IDENTITY).unwrap();
    let frame = vec![0u8; 752 * 480 * 3];
    assert!(matches!(
        table.apply_to_vec(&frame, 640, 480),
        Err(RemapError::FrameSize { .. })
    ));
    assert!(matches!(
        table.apply_to_vec(&frame[..1000], 752, 480),
        Err(RemapError::BufferLength { .. })
    ));
    let mut out = vec![0.0; 10];
    assert!(matches!(
        table.apply(&frame, 752, 480, &mut out),
        Err(RemapError::OutputLength { .. })
    ));
    let bad = Camera {
        fx: f64::NAN,
        ..cam
    };
    assert!(matches!(
        RemapTable::new(&bad, &TargetSpec::default(), &IDENTITY),
        Err(RemapError::Camera(CameraError::NonFinite("fx")))
    ));
    let bad_norm = Normalization {
        mean: [0.0; 3],
        std: [0.0, 1.0, 1.0],
    };
    assert!(matches!(
        RemapTable::new(&cam, &TargetSpec::default(), &bad_norm),
        Err(RemapError::Normalization)
    ));
}

#[test]
fn unusable_image_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    // A valid RGB PNG, then truncated.
    let rgb = image::RgbImage::from_fn(32, 24, |x, y| image::Rgb([x as u8, y as u8, 7]));
    let ok = dir.path().join("ok.png");
    rgb.save(&ok).unwrap();
    let frame = load_rgb8(&ok).unwrap();
    assert_eq!(
        (frame.width, frame.height, frame.data.len()),
        (32, 24, 32 * 24 * 3)
    );
    let bytes = std::fs::read(&ok).unwrap();
    let truncated = dir.path().join("truncated.png");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    assert!(matches!(
        load_rgb8(&truncated),
        Err(ImageInputError::Decode { .. })
    ));
    let garbage = dir.path().join("garbage.jpg");
    std::fs::write(&garbage, b"not an image at all").unwrap();
    assert!(matches!(
        load_rgb8(&garbage),
        Err(ImageInputError::Decode { .. })
    ));
    assert!(matches!(
        load_rgb8(&dir.path().join("missing.png")),
        Err(ImageInputError::Io { .. })
    ));
    let gray = dir.path().join("gray.png");
    image::GrayImage::from_pixel(8, 8, image::Luma([3]))
        .save(&gray)
        .unwrap();
    assert_eq!(load_rgb8(&gray).unwrap().data, vec![3u8; 8 * 8 * 3]);
    let gray16 = dir.path().join("gray16.png");
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(8, 8, image::Luma([3]))
        .save(&gray16)
        .unwrap();
    assert!(matches!(
        load_rgb8(&gray16),
        Err(ImageInputError::Grayscale { .. })
    ));
    let deep = dir.path().join("deep.png");
    image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_pixel(8, 8, image::Rgb([1, 2, 3]))
        .save(&deep)
        .unwrap();
    assert!(matches!(
        load_rgb8(&deep),
        Err(ImageInputError::Depth { .. })
    ));
}
