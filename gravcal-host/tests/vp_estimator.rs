//! The VP estimator on rendered frames with a known answer: a panorama of thin vertical
//! stripes (world-vertical lines) and a few horizontal bands, seen from tilted cameras.
use gravcal_host::backbone::camera::{Camera, Distortion};
use gravcal_host::labels::gravity_label;
use gravcal_host::panorama::Panorama;
use gravcal_host::render::{RayTable, RenderSettings, render};
use gravcal_host::vp_estimator::{Pinhole, VpError, VpSettings, estimate_gravity};
use gravcal_nostd::geometry::angle_rad_f64;
use gravcal_nostd::nalgebra::{Matrix3, UnitQuaternion, Vector3};
use gravcal_nostd::sim::SimRng;

/// Equirectangular texture: grey background, ~40 vertical stripes of random width and colour
/// at random longitudes (columns of constant colour), and three horizontal bands.
fn striped_panorama(seed: u64) -> Panorama {
    let (w, h) = (2048usize, 1024usize);
    let mut rng = SimRng::new(seed, 7);
    let mut col = vec![0.25f32; w];
    for _ in 0..40 {
        let x0 = (rng.uniform() * w as f64) as usize;
        let width = 3 + (rng.uniform() * 10.0) as usize;
        let c = if rng.sign() > 0.0 { 0.9 } else { 0.03 } as f32;
        for dx in 0..width {
            col[(x0 + dx) % w] = c;
        }
    }
    let bands = [
        (300usize, 320usize, 0.6f32),
        (560, 575, 0.1),
        (700, 740, 0.5),
    ];
    let rgb = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let v = bands
                .iter()
                .find(|(a, b, _)| (*a..*b).contains(&y))
                .map_or(col[x], |b| b.2);
            [v; 3]
        })
        .collect();
    Panorama {
        name: "stripes".into(),
        width: w,
        height: h,
        rgb,
        hdr: true,
    }
}

/// Camera → Z-up world rotation of a camera looking along yaw, then pitched up and rolled.
fn orientation(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> UnitQuaternion<f64> {
    // Level, looking along world +Y: CV x = world x, CV y = world −z, CV z = world y.
    let level =
        UnitQuaternion::from_matrix(&Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0));
    let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians());
    // In the CV frame: pitch about X (positive turns the optical axis Z towards −Y, up), roll
    // about the optical axis.
    let pitch = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch_deg.to_radians());
    let roll = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll_deg.to_radians());
    yaw * level * pitch * roll
}

#[test]
fn vertical_vanishing_point_gives_gravity_of_tilted_cameras() {
    let pano = striped_panorama(11);
    let cam = Camera::new(320, 240, 260.0, 260.0, 159.5, 119.5, Distortion::None).unwrap();
    let pinhole = Pinhole::new(cam.fx, cam.fy, cam.cx, cam.cy).unwrap();
    let mut rng = SimRng::new(5, 0);
    let table = RayTable::new(&cam, 2, &mut rng);
    let settings = RenderSettings {
        blur_steps: 1,
        ..Default::default()
    };
    let cases = [
        (0.0, 0.0, 0.0),
        (30.0, 25.0, 0.0),
        (80.0, -30.0, 10.0),
        (140.0, 10.0, -35.0),
        (200.0, 40.0, 0.0),
        (260.0, -40.0, 20.0),
        (320.0, 15.0, 40.0),
        (10.0, -20.0, -40.0),
    ];
    let mut worst: f64 = 0.0;
    for (k, &(yaw, pitch, roll)) in cases.iter().enumerate() {
        let r = orientation(yaw, pitch, roll);
        let img = render(&pano, &table, &r, &Vector3::zeros(), &settings, &mut rng);
        let gray = image::DynamicImage::ImageRgb8(img).into_luma8();
        let est = estimate_gravity(&gray, &pinhole, &VpSettings::default(), k as u64)
            .unwrap_or_else(|e| panic!("yaw {yaw} pitch {pitch} roll {roll}: {e}"));
        let truth = gravity_label(&r);
        let err = angle_rad_f64(&est.g_cam, &truth).to_degrees();
        eprintln!(
            "yaw {yaw:5.0} pitch {pitch:5.0} roll {roll:5.0}: error {err:.3}°, {} inliers / {} segments, {} VPs",
            est.inliers, est.segments, est.candidates
        );
        assert!((est.g_cam.norm() - 1.0).abs() < 1e-9);
        assert!(
            err < 1.0,
            "yaw {yaw} pitch {pitch} roll {roll}: error {err}°"
        );
        worst = worst.max(err);
    }
    eprintln!("worst error {worst:.3}°");
}

#[test]
fn flat_image_has_not_enough_lines() {
    let pinhole = Pinhole::new(260.0, 260.0, 159.5, 119.5).unwrap();
    let grey = image::GrayImage::from_pixel(320, 240, image::Luma([128]));
    let r = estimate_gravity(&grey, &pinhole, &VpSettings::default(), 0);
    assert!(
        matches!(r, Err(VpError::NotEnoughLines { segments: 0, .. })),
        "{r:?}"
    );
    // Degenerate sizes: no panic either.
    for (w, h) in [(0, 0), (1, 1), (2, 300)] {
        let tiny = image::GrayImage::new(w, h);
        assert!(estimate_gravity(&tiny, &pinhole, &VpSettings::default(), 0).is_err());
    }
}
