//! Atomic output files: write to a temporary file beside the target, then rename into place,
//! so a crash or a kill never leaves a half-written file that a later step would accept.

use std::io::{self, Write};
use std::path::Path;

/// Writes a file atomically: `fill` writes into a temporary file in the target's directory,
/// which is flushed, synced and renamed over `path` only if `fill` succeeds.
pub fn write_atomic<E, F>(path: &Path, fill: F) -> Result<(), E>
where
    E: From<io::Error>,
    F: FnOnce(&mut io::BufWriter<&mut std::fs::File>) -> Result<(), E>,
{
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".gravcal-")
        .suffix(".tmp")
        .tempfile_in(&dir)?;
    {
        let mut w = io::BufWriter::new(tmp.as_file_mut());
        fill(&mut w)?;
        w.flush()?;
    }
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| E::from(e.error))?;
    Ok(())
}
