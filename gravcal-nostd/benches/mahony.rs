//! ns per Mahony update, against the `fusion-ahrs` crate (a Rust port of x-io Fusion) on the
//! same simulated hand-held stream (200 Hz, phone-class sensor, 10 000 samples).
//!
//! Run: `cargo bench -p gravcal-nostd --features sim --bench mahony`
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use gravcal_nostd::mahony::{Mahony, MahonySettings};
use gravcal_nostd::nalgebra::Vector3;
use gravcal_nostd::sim::{ImuSimulator, Profile, SensorModel, SimConfig};
use std::hint::black_box;

const N: usize = 10_000;
const RATE_HZ: f64 = 200.0;

fn stream() -> Vec<(Vector3<f32>, Vector3<f32>, f32)> {
    let config = SimConfig::new(Profile::Handheld, SensorModel::phone())
        .with_rate_hz(RATE_HZ)
        .with_seed(1);
    ImuSimulator::new(config)
        .take(N)
        .map(|s| (s.gyro_rad_s, s.accel_m_s2, (1.0 / RATE_HZ) as f32))
        .collect()
}

fn bench(c: &mut Criterion) {
    let data = stream();
    let mut g = c.benchmark_group("mahony_update");
    g.throughput(Throughput::Elements(N as u64));
    for (name, settings) in [
        ("gravcal_default", MahonySettings::default()),
        (
            "gravcal_rejection_20deg",
            MahonySettings {
                accel_rejection_deg: 20.0,
                ..Default::default()
            },
        ),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                // Both filters are asked for the gravity direction after every update, the
                // quantity GravCal uses; summing it keeps the work from being optimised away.
                let mut f = Mahony::new(settings);
                let mut acc = Vector3::zeros();
                for (gy, ac, dt) in &data {
                    if let Ok(o) = f.update(black_box(gy), black_box(ac), *dt) {
                        acc += o.g_body().into_inner();
                    }
                }
                acc
            })
        });
    }
    // fusion-ahrs takes deg/s and g; convert outside the timed loop.
    let fdata: Vec<([f32; 3], [f32; 3], f32)> = data
        .iter()
        .map(|(gy, ac, dt)| {
            (
                (gy * (180.0 / core::f32::consts::PI)).into(),
                (ac / 9.80665).into(),
                *dt,
            )
        })
        .collect();
    g.bench_function("fusion_ahrs_no_magnetometer", |b| {
        b.iter(|| {
            let mut ahrs = fusion_ahrs::Ahrs::new();
            let mut acc = [0.0f32; 3];
            for (gy, ac, dt) in &fdata {
                ahrs.set_sample_period(*dt);
                ahrs.update_no_magnetometer(black_box(*gy), black_box(*ac));
                let g = ahrs.gravity();
                acc[0] += g.x;
                acc[1] += g.y;
                acc[2] += g.z;
            }
            acc
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
