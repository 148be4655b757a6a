//! Seconds per epoch and peak memory on synthetic cached features:
//! `cargo run --release -p gravcal-train --example bench_epoch -- [FRAMES] [C] [EPOCHS] [H_p,H_c,H_i]`
//! (default 20000 frames of 1280 features, 2 epochs, default hidden sizes).

use gravcal_train::run::{DEFAULT_CALIBRATION_FRAMES, RunArgs, run};
use gravcal_train::train::TrainConfig;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let frames: usize = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let c: usize = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(1280);
    let epochs: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(2);
    let hidden = a.get(4).and_then(|s| {
        let v: Vec<usize> = s.split(',').filter_map(|p| p.parse().ok()).collect();
        (v.len() == 3).then(|| (v[0], v[1], v[2]))
    });
    let dir = tempfile::tempdir().expect("temporary folder");
    let sessions = 50;
    let t = std::time::Instant::now();
    gravcal_train::synthetic::make_dataset(
        &dir.path().join("data"),
        sessions,
        frames / sessions,
        c,
        1,
    )
    .expect("synthetic dataset");
    eprintln!("dataset written in {:.1}s", t.elapsed().as_secs_f64());
    let args = RunArgs {
        dataset: dir.path().join("data"),
        out: dir.path().join("model"),
        init: None,
        config: TrainConfig {
            epochs,
            hidden,
            progress: true,
            ..TrainConfig::default()
        },
        calibration_frames: DEFAULT_CALIBRATION_FRAMES,
        command_line: a.join(" "),
        echo: true,
        gate_from: Vec::new(),
        fusion_from: Vec::new(),
    };
    match run(&args) {
        Ok(m) => println!(
            "{} train frames, C={c}, dims {:?}: {:.2} s/epoch, peak memory {:.0} MiB, int8 blob {} bytes",
            m.data.train_frames, m.dims, m.seconds_per_epoch, m.peak_rss_mib, m.blob_bytes.int8
        ),
        Err(e) => eprintln!("bench_epoch: {e}"),
    }
}
