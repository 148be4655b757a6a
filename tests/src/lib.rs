//! Helpers shared by the workspace-level integration tests in `tests/tests/`.
use std::path::PathBuf;

/// The `shared/` folder with the real third-party data: `$GRAVCAL_SHARED`, else `../shared`
/// beside the checkout. `None` (with a message on stderr) when it is absent, unless
/// `GRAVCAL_REQUIRE_SHARED=1` (set by `.ci/run`), in which case absence is a test failure.
pub fn shared_dir() -> Option<PathBuf> {
    let candidate = std::env::var_os("GRAVCAL_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared"));
    if candidate.join("data").is_dir() {
        return Some(candidate);
    }
    let msg = format!(
        "real data not found at {} (set GRAVCAL_SHARED to the folder holding data/)",
        candidate.display()
    );
    if std::env::var("GRAVCAL_REQUIRE_SHARED").is_ok_and(|v| v == "1") {
        panic!("{msg}, and GRAVCAL_REQUIRE_SHARED=1");
    }
    eprintln!("SKIPPED: {msg}");
    None
}
