//! Atomic output files: write to a temporary file beside the target, then rename into place,
//! so a crash or a kill never leaves a half-written file that a later step would accept.

use std::io::{self, Write};
use std::path::Path;

/// Name prefix and suffix of [`write_atomic`]'s temporary files.
pub const TEMP_PREFIX: &str = ".gravcal-";
pub const TEMP_SUFFIX: &str = ".tmp";

/// Removes the temporary files that a killed [`write_atomic`] left under `dir` (recursively;
/// only names `.gravcal-*.tmp`, which nothing but `write_atomic` makes). A process killed
/// between creating and renaming its temporary file cannot remove it itself; a run that
/// continues the output folder calls this first. Not for folders another process is writing.
/// Returns how many were removed.
pub fn remove_stale_temps(dir: &Path) -> io::Result<usize> {
    let mut removed = 0;
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(e),
    };
    for entry in entries {
        let entry = entry?;
        let ty = entry.file_type()?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if ty.is_dir() {
            removed += remove_stale_temps(&entry.path())?;
        } else if ty.is_file() && name.starts_with(TEMP_PREFIX) && name.ends_with(TEMP_SUFFIX) {
            std::fs::remove_file(entry.path())?;
            removed += 1;
        }
    }
    Ok(removed)
}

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
        .prefix(TEMP_PREFIX)
        .suffix(TEMP_SUFFIX)
        .tempfile_in(&dir)?;
    {
        let mut w = io::BufWriter::new(tmp.as_file_mut());
        fill(&mut w)?;
        w.flush()?;
    }
    // Temporary files are created private (0600); the result gets the permissions of a file
    // made by `File::create` (0666 less the umask), as a user expects of an output file.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o666 & !umask()))?;
    }
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| E::from(e.error))?;
    Ok(())
}

/// Gives a directory made by `tempfile` (private, 0700) the permissions of one made by
/// `create_dir` (0777 less the umask), before it is renamed into place.
pub fn set_public_dir_permissions(dir: &Path) -> io::Result<()> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o777 & !umask()))?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// The process's umask (read by creating a probe file would race; `umask(2)` cannot be read
/// without setting it, so this reads `/proc/self/status`, falling back to 022).
#[cfg(unix)]
fn umask() -> u32 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("Umask:"))
                .and_then(|v| u32::from_str_radix(v.trim(), 8).ok())
        })
        .unwrap_or(0o022)
}

/// Replaces the directory `dir` as a whole: `fill` writes the new contents into a hidden
/// staging directory beside it (`.NAME.staging-*`), which is synced and then swapped in, so
/// a reader sees the old directory, no directory, or the complete new one — never a mix of
/// old and new files. Staging and old copies left by a killed process are removed first
/// (two processes replacing the same directory at once are not supported).
pub fn replace_dir<T, E, F>(dir: &Path, fill: F) -> Result<T, E>
where
    E: From<io::Error>,
    F: FnOnce(&Path) -> Result<T, E>,
{
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let name = dir
        .file_name()
        .ok_or_else(|| io::Error::other(format!("{}: not a directory name", dir.display())))?
        .to_string_lossy()
        .into_owned();
    std::fs::create_dir_all(&parent)?;
    let staging_prefix = format!(".{name}.staging-");
    let old_prefix = format!(".{name}.old-");
    for entry in std::fs::read_dir(&parent)?.flatten() {
        let n = entry.file_name().to_string_lossy().into_owned();
        if n.starts_with(&staging_prefix) || n.starts_with(&old_prefix) {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
    let staging = tempfile::Builder::new()
        .prefix(&staging_prefix)
        .tempdir_in(&parent)?;
    let out = fill(staging.path())?;
    for entry in std::fs::read_dir(staging.path())?.flatten() {
        if entry.file_type().is_ok_and(|t| t.is_file()) {
            std::fs::File::open(entry.path())?.sync_all()?;
        }
    }
    set_public_dir_permissions(staging.path())?;
    let staging = staging.keep();
    if dir.exists() {
        let old = tempfile::Builder::new()
            .prefix(&old_prefix)
            .tempdir_in(&parent)?
            .keep();
        // `rename` onto an existing empty directory replaces it.
        std::fs::rename(dir, &old)?;
        std::fs::rename(&staging, dir)?;
        let _ = std::fs::remove_dir_all(&old);
    } else {
        std::fs::rename(&staging, dir)?;
    }
    if let Ok(d) = std::fs::File::open(&parent) {
        let _ = d.sync_all();
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(unix)]
    #[test]
    fn atomic_files_are_not_private() {
        use std::os::unix::fs::PermissionsExt;
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join("out.txt");
        write_atomic(&p, |w| io::Write::write_all(w, b"x")).unwrap();
        let mode = std::fs::metadata(&p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o666 & !umask(), "{mode:o}");
        assert!(mode & 0o044 != 0 || umask() & 0o044 == 0o044, "{mode:o}");
    }

    #[test]
    fn stale_temporary_files_are_removed_and_nothing_else() {
        let tmp = tempfile::tempdir().unwrap();
        let sub = tmp.path().join("sessions/a");
        std::fs::create_dir_all(&sub).unwrap();
        for n in [
            ".gravcal-x1.tmp",
            "frames.csv",
            ".gravcal-keep.csv",
            "other.tmp",
        ] {
            std::fs::write(sub.join(n), b"x").unwrap();
        }
        std::fs::write(tmp.path().join(".gravcal-y2.tmp"), b"x").unwrap();
        assert_eq!(remove_stale_temps(tmp.path()).unwrap(), 2);
        let mut left: Vec<String> = std::fs::read_dir(&sub)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, [".gravcal-keep.csv", "frames.csv", "other.tmp"]);
        assert!(!tmp.path().join(".gravcal-y2.tmp").exists());
        assert_eq!(remove_stale_temps(&tmp.path().join("missing")).unwrap(), 0);
    }

    #[test]
    fn replace_dir_swaps_whole_directories() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("model");
        replace_dir(&dir, |d| {
            std::fs::write(d.join("a"), "1")?;
            std::fs::write(d.join("b"), "1")
        })
        .unwrap();
        assert_eq!(std::fs::read_to_string(dir.join("a")).unwrap(), "1");
        // A failing fill leaves the old directory untouched.
        let err: Result<(), io::Error> = replace_dir(&dir, |d| {
            std::fs::write(d.join("a"), "2")?;
            Err(io::Error::other("boom"))
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read_to_string(dir.join("a")).unwrap(), "1");
        // A new version replaces every file; files it does not write are gone.
        replace_dir(&dir, |d| std::fs::write(d.join("a"), "3")).unwrap();
        assert_eq!(std::fs::read_to_string(dir.join("a")).unwrap(), "3");
        assert!(!dir.join("b").exists());
        // Leftovers of a killed run beside it are cleaned up; nothing else is left.
        std::fs::create_dir(tmp.path().join(".model.staging-dead")).unwrap();
        replace_dir(&dir, |d| std::fs::write(d.join("a"), "4")).unwrap();
        let names: Vec<String> = std::fs::read_dir(tmp.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["model".to_string()]);
    }
}
