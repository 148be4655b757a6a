//! Replays the committed fuzz corpora (`fuzz/corpus/<target>/`) and the inputs of fixed
//! findings (`fuzz/regressions/<target>/`) through the fuzz targets' bodies, on the stable
//! toolchain: `cargo test` exercises every input the fuzzer kept, without nightly or libFuzzer.

use std::path::{Path, PathBuf};

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz")
}

/// Every file of `fuzz/<kind>/<target>/`, sorted.
fn inputs(kind: &str, target: &str) -> Vec<PathBuf> {
    let dir = fuzz_dir().join(kind).join(target);
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .map(|e| e.expect("directory entry").path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    files
}

fn replay(target: &str, body: fn(&[u8])) {
    let corpus = inputs("corpus", target);
    assert!(
        !corpus.is_empty(),
        "no corpus for fuzz target `{target}` under {}",
        fuzz_dir().display()
    );
    for path in corpus.iter().chain(&inputs("regressions", target)) {
        let data = std::fs::read(path).expect("read corpus file");
        let name = path.display().to_string();
        if let Err(e) = std::panic::catch_unwind(|| body(&data)) {
            let msg = e
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            panic!("fuzz target `{target}` panicked on {name}: {msg}");
        }
    }
}

#[test]
fn blob_corpus() {
    replay("blob", gravcal_nostd::fuzz_entry::blob);
}

#[test]
fn mahony_corpus() {
    replay("mahony", gravcal_nostd::fuzz_entry::mahony);
}

#[test]
fn imu_csv_corpus() {
    replay("imu_csv", gravcal_host::fuzz_entry::imu_csv);
}

#[test]
fn stray_corpus() {
    replay("stray", gravcal_host::fuzz_entry::stray);
}

#[test]
fn euroc_corpus() {
    replay("euroc", gravcal_host::fuzz_entry::euroc);
}

#[test]
fn camera_corpus() {
    replay("camera", gravcal_host::fuzz_entry::camera);
}

#[test]
fn manifest_corpus() {
    replay("manifest", gravcal_host::fuzz_entry::manifest);
}
