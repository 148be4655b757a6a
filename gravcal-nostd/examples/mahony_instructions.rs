//! Runs one filter over the benchmark stream, for instruction counting under valgrind, which is
//! repeatable on a loaded machine where wall-clock benchmarks are not:
//!
//! ```text
//! cargo build --release -p gravcal-nostd --features sim --example mahony_instructions
//! for f in none gravcal gravcal-reject fusion; do
//!   valgrind --tool=callgrind --callgrind-out-file=/dev/null \
//!     target/release/examples/mahony_instructions $f 2>&1 | grep refs
//! done
//! ```
//! (instructions per update = (refs(filter) − refs(none)) / 100 000).
use gravcal_nostd::mahony::{Mahony, MahonySettings};
use gravcal_nostd::nalgebra::Vector3;
use gravcal_nostd::sim::{ImuSimulator, Profile, SensorModel, SimConfig};
use std::hint::black_box;

fn main() {
    let which = std::env::args().nth(1).unwrap_or_else(|| "gravcal".into());
    let config = SimConfig::new(Profile::Handheld, SensorModel::phone())
        .with_rate_hz(200.0)
        .with_seed(1);
    let data: Vec<_> = ImuSimulator::new(config)
        .take(10_000)
        .map(|s| (s.gyro_rad_s, s.accel_m_s2))
        .collect();
    let dt = 1.0 / 200.0;
    let mut acc = Vector3::<f32>::zeros();
    for _ in 0..10 {
        match which.as_str() {
            "none" => {
                for (g, a) in &data {
                    acc += black_box(g) + black_box(a);
                }
            }
            "gravcal" | "gravcal-reject" => {
                let rej = if which == "gravcal" { 0.0 } else { 20.0 };
                let mut f = Mahony::new(MahonySettings {
                    accel_rejection_deg: rej,
                    ..Default::default()
                });
                for (g, a) in &data {
                    if let Ok(o) = f.update(black_box(g), black_box(a), dt) {
                        acc += o.g_body().into_inner();
                    }
                }
            }
            "fusion" => {
                let mut ahrs = fusion_ahrs::Ahrs::new();
                for (g, a) in &data {
                    let gd: [f32; 3] = (black_box(g) * 57.295_78).into();
                    let ag: [f32; 3] = (black_box(a) / 9.80665).into();
                    ahrs.set_sample_period(dt);
                    ahrs.update_no_magnetometer(gd, ag);
                    let v = ahrs.gravity();
                    acc += Vector3::new(v.x, v.y, v.z);
                }
            }
            other => panic!("unknown filter {other}: none | gravcal | gravcal-reject | fusion"),
        }
    }
    println!("{acc:?}");
}
