//! IMU streams as CSV: reading (columns found by name) and writing.
//!
//! Input: a header row, then one sample per row. Required columns, in any order: `t_s` (seconds),
//! `gyr_x`, `gyr_y`, `gyr_z` (rad/s), `acc_x`, `acc_y`, `acc_z` (m/s², specific force: +9.81 on
//! the up axis at rest). Other columns are ignored unless asked for by name as *extra* columns
//! (e.g. the truth columns of `../shared/data/imu/*`), which may be empty per row.
//!
//! Row policy (documented in the README): a row whose required fields are empty or not numbers,
//! or whose timestamp does not increase, is **skipped and counted** by reason, with the first
//! few row numbers kept for the message — real logs have such rows (a dropped field, a
//! duplicated line), and one bad row must not discard an hour of data. A file that is not CSV,
//! lacks a required column or has no valid row is an error naming the file and what is missing.

use std::fmt;
use std::path::{Path, PathBuf};

/// The required input columns, in output order.
pub const REQUIRED_COLUMNS: [&str; 7] =
    ["t_s", "gyr_x", "gyr_y", "gyr_z", "acc_x", "acc_y", "acc_z"];

/// How many offending row numbers a [`SkipCount`] remembers.
const KEEP_ROWS: usize = 5;

/// Errors reading an IMU CSV.
#[derive(Debug, thiserror::Error)]
pub enum ImuCsvError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The CSV layer failed (bad UTF-8, unequal row lengths, ...).
    #[error("{path}: line {line}: not valid CSV: {message}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number where it failed (0 if unknown).
        line: u64,
        /// What the CSV parser said.
        message: String,
    },
    /// A required (or requested extra) column is not in the header.
    #[error("{path}: missing column `{column}` (header has: {header})")]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// The missing column.
        column: String,
        /// The header as found.
        header: String,
    },
    /// A column name appears twice, so "found by name" would be ambiguous.
    #[error("{path}: column `{column}` appears more than once in the header")]
    DuplicateColumn {
        /// The file.
        path: PathBuf,
        /// The repeated column.
        column: String,
    },
    /// The file has no header line at all.
    #[error("{path}: empty file (expected a header line with the columns {expected})")]
    Empty {
        /// The file.
        path: PathBuf,
        /// The required columns.
        expected: String,
    },
    /// No row survived the row policy.
    #[error("{path}: no valid sample rows ({skipped})")]
    NoRows {
        /// The file.
        path: PathBuf,
        /// What was skipped and why.
        skipped: SkippedRows,
    },
}

/// A count of skipped rows with the first few (1-based, header = line 1) line numbers.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SkipCount {
    /// Number of rows skipped for this reason.
    pub count: usize,
    /// The first few line numbers.
    pub first_lines: Vec<u64>,
}

impl SkipCount {
    fn push(&mut self, line: u64) {
        self.count += 1;
        if self.first_lines.len() < KEEP_ROWS {
            self.first_lines.push(line);
        }
    }
}

/// Rows skipped while reading, by reason.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SkippedRows {
    /// A required field was empty or not a number (or not finite).
    pub bad_field: SkipCount,
    /// The timestamp was not greater than the previous valid row's.
    pub non_increasing_time: SkipCount,
}

impl SkippedRows {
    /// Total rows skipped.
    pub fn total(&self) -> usize {
        self.bad_field.count + self.non_increasing_time.count
    }
}

impl fmt::Display for SkippedRows {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let lines = |s: &SkipCount| {
            s.first_lines
                .iter()
                .map(|l| l.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        write!(
            f,
            "{} rows with an empty, non-numeric or non-finite required field{}; {} rows with a \
             timestamp not after the previous one{}",
            self.bad_field.count,
            if self.bad_field.count > 0 {
                format!(" (lines {}…)", lines(&self.bad_field))
            } else {
                String::new()
            },
            self.non_increasing_time.count,
            if self.non_increasing_time.count > 0 {
                format!(" (lines {}…)", lines(&self.non_increasing_time))
            } else {
                String::new()
            },
        )
    }
}

/// One IMU sample as read.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuRow {
    /// Time, seconds.
    pub t_s: f64,
    /// Gyro, rad/s.
    pub gyro_rad_s: [f32; 3],
    /// Accelerometer specific force, m/s².
    pub accel_m_s2: [f32; 3],
}

/// An IMU stream read from CSV, with any requested extra columns.
#[derive(Clone, Debug, Default)]
pub struct ImuTable {
    /// The valid rows, timestamps strictly increasing.
    pub rows: Vec<ImuRow>,
    /// Requested extra columns by name, one value per valid row (`None` where empty or not a number).
    pub extra: Vec<(String, Vec<Option<f64>>)>,
    /// What was skipped.
    pub skipped: SkippedRows,
}

impl ImuTable {
    /// An extra column by name.
    pub fn extra(&self, name: &str) -> Option<&[Option<f64>]> {
        self.extra
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_slice())
    }
}

/// The header names of a CSV file (for deciding which extra columns to ask for).
pub fn read_header(path: &Path) -> Result<Vec<String>, ImuCsvError> {
    let mut rdr = open(path)?;
    let h = rdr.headers().map_err(|e| csv_err(path, e))?;
    Ok(h.iter().map(normalize_column).collect())
}

/// Where the required quantities are in a file: column names (t, gyro x/y/z, accel x/y/z),
/// the factor that turns the time column into seconds, and the factor that turns the
/// accelerometer columns into m/s² of specific force.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuLayout {
    /// Column names in the order t, gyro x, y, z, accel x, y, z.
    pub columns: [&'static str; 7],
    /// Seconds per unit of the time column.
    pub time_scale: f64,
    /// m/s² of specific force per unit of the accelerometer columns (negative for files that
    /// store acceleration with the opposite sign, like iOS's CoreMotion).
    pub accel_scale: f64,
}

impl ImuLayout {
    /// This project's columns (`t_s, gyr_*, acc_*`), seconds and m/s².
    pub const GRAVCAL: ImuLayout = ImuLayout {
        columns: REQUIRED_COLUMNS,
        time_scale: 1.0,
        accel_scale: 1.0,
    };
}

/// A header name as written, normalised for matching: trimmed, a leading `#` removed and a
/// trailing unit in brackets dropped (EuRoC writes `#timestamp [ns]`, `w_RS_S_x [rad s^-1]`).
pub fn normalize_column(name: &str) -> String {
    let n = name.trim().trim_start_matches('#').trim();
    match n.find(" [") {
        Some(i) => n[..i].trim().to_string(),
        None => n.to_string(),
    }
}

/// Reads an IMU CSV. `extra` names further columns to return; a missing `required_extra`
/// column is an error, a missing `optional_extra` column is simply absent from the result.
pub fn read_imu_csv(
    path: &Path,
    required_extra: &[&str],
    optional_extra: &[&str],
) -> Result<ImuTable, ImuCsvError> {
    read_imu_csv_with(path, &ImuLayout::GRAVCAL, required_extra, optional_extra)
}

/// [`read_imu_csv`] for any column layout.
pub fn read_imu_csv_with(
    path: &Path,
    layout: &ImuLayout,
    required_extra: &[&str],
    optional_extra: &[&str],
) -> Result<ImuTable, ImuCsvError> {
    let f = std::fs::File::open(path).map_err(|e| ImuCsvError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    parse_imu_csv(f, path, layout, required_extra, optional_extra)
}

/// [`read_imu_csv_with`] on any reader; `path` only names the source in errors.
pub fn parse_imu_csv<R: std::io::Read>(
    input: R,
    path: &Path,
    layout: &ImuLayout,
    required_extra: &[&str],
    optional_extra: &[&str],
) -> Result<ImuTable, ImuCsvError> {
    let mut rdr = csv_reader(input);
    let header: Vec<String> = rdr
        .headers()
        .map_err(|e| csv_err(path, e))?
        .iter()
        .map(normalize_column)
        .collect();
    if header.iter().all(|h| h.is_empty()) {
        return Err(ImuCsvError::Empty {
            path: path.to_path_buf(),
            expected: layout.columns.join(","),
        });
    }
    for (i, name) in header.iter().enumerate() {
        if header[..i].contains(name) && !name.is_empty() {
            return Err(ImuCsvError::DuplicateColumn {
                path: path.to_path_buf(),
                column: name.clone(),
            });
        }
    }
    let find = |name: &str| header.iter().position(|h| h == name);
    let missing = |name: &str| ImuCsvError::MissingColumn {
        path: path.to_path_buf(),
        column: name.to_string(),
        header: header.join(","),
    };
    let mut req = [0usize; 7];
    for (slot, name) in req.iter_mut().zip(layout.columns) {
        *slot = find(name).ok_or_else(|| missing(name))?;
    }
    let mut extra_idx: Vec<(String, usize)> = Vec::new();
    for name in required_extra {
        extra_idx.push((name.to_string(), find(name).ok_or_else(|| missing(name))?));
    }
    for name in optional_extra {
        if let Some(i) = find(name) {
            extra_idx.push((name.to_string(), i));
        }
    }

    let mut table = ImuTable {
        extra: extra_idx
            .iter()
            .map(|(n, _)| (n.clone(), Vec::new()))
            .collect(),
        ..Default::default()
    };
    let mut last_t = f64::NEG_INFINITY;
    let mut record = csv::StringRecord::new();
    loop {
        match rdr.read_record(&mut record) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => return Err(csv_err(path, e)),
        }
        let line = record.position().map_or(0, |p| p.line());
        let mut vals = [0f64; 7];
        let mut ok = true;
        for (v, &i) in vals.iter_mut().zip(&req) {
            match record.get(i).and_then(parse_num) {
                Some(x) => *v = x,
                None => {
                    ok = false;
                    break;
                }
            }
        }
        if ok {
            vals[0] *= layout.time_scale;
            for v in &mut vals[4..] {
                *v *= layout.accel_scale;
            }
            // Values beyond f32 range (after the unit scale: 3e38 g is not a finite m/s² in
            // f32) become infinite on conversion: treat them as bad fields too.
            ok = vals[0].is_finite() && vals[1..].iter().all(|v| (*v as f32).is_finite());
        }
        if !ok {
            table.skipped.bad_field.push(line);
            continue;
        }
        if vals[0] <= last_t {
            table.skipped.non_increasing_time.push(line);
            continue;
        }
        last_t = vals[0];
        table.rows.push(ImuRow {
            t_s: vals[0],
            gyro_rad_s: [vals[1] as f32, vals[2] as f32, vals[3] as f32],
            accel_m_s2: [vals[4] as f32, vals[5] as f32, vals[6] as f32],
        });
        for ((_, col), (_, i)) in table.extra.iter_mut().zip(&extra_idx) {
            col.push(record.get(*i).and_then(parse_num));
        }
    }
    if table.rows.is_empty() {
        return Err(ImuCsvError::NoRows {
            path: path.to_path_buf(),
            skipped: table.skipped,
        });
    }
    Ok(table)
}

fn parse_num(s: &str) -> Option<f64> {
    let v: f64 = s.trim().parse().ok()?;
    v.is_finite().then_some(v)
}

fn open(path: &Path) -> Result<csv::Reader<std::fs::File>, ImuCsvError> {
    let f = std::fs::File::open(path).map_err(|e| ImuCsvError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    Ok(csv_reader(f))
}

fn csv_reader<R: std::io::Read>(input: R) -> csv::Reader<R> {
    csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(false)
        .from_reader(input)
}

fn csv_err(path: &Path, e: csv::Error) -> ImuCsvError {
    let line = e.position().map_or(0, |p| p.line());
    match e.into_kind() {
        csv::ErrorKind::Io(source) => ImuCsvError::Io {
            path: path.to_path_buf(),
            source,
        },
        kind => ImuCsvError::Csv {
            path: path.to_path_buf(),
            line,
            message: format!("{kind:?}"),
        },
    }
}

/// Header of a simulated stream: the input columns plus the truth.
pub const SIM_HEADER: &str = "t_s,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z,true_qw,true_qx,true_qy,true_qz,true_g_x,true_g_y,true_g_z";

/// Writes simulated samples as CSV ([`SIM_HEADER`]) atomically: the input columns that
/// `gravcal prior` reads and the truth (`true_q*` body → world, `true_g_*` gravity in the body
/// frame) that it scores against.
pub fn write_sim_csv<I>(path: &Path, samples: I) -> std::io::Result<usize>
where
    I: IntoIterator<Item = gravcal_nostd::sim::ImuSample>,
{
    use std::io::Write;
    let mut n = 0;
    crate::atomic::write_atomic(path, |w| {
        writeln!(w, "{SIM_HEADER}")?;
        for s in samples {
            let (g, a, q, gb) = (s.gyro_rad_s, s.accel_m_s2, s.q_body_to_world, s.g_body);
            writeln!(
                w,
                "{:.6},{:.7},{:.7},{:.7},{:.6},{:.6},{:.6},{:.8},{:.8},{:.8},{:.8},{:.8},{:.8},{:.8}",
                s.t_s, g.x, g.y, g.z, a.x, a.y, a.z, q.w, q.i, q.j, q.k, gb.x, gb.y, gb.z
            )?;
            n += 1;
        }
        Ok::<(), std::io::Error>(())
    })?;
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn file(text: &str) -> tempfile::NamedTempFile {
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(text.as_bytes()).unwrap();
        f
    }

    #[test]
    fn reads_columns_by_name_and_skips_bad_rows() {
        let f = file(
            "acc_x,acc_y,acc_z,foo,t_s,gyr_x,gyr_y,gyr_z,ref\n\
             0,0,9.8,a,0.0,0,0,0,1\n\
             0,0,9.8,a,0.01,0,,0,1\n\
             0,0,9.8,a,0.01,0,0,0,\n\
             0,0,9.8,a,0.005,0,0,0,2\n\
             0,0,nan,a,0.03,0,0,0,2\n\
             0,0,9.8,a,0.04,0.1,0.2,0.3,x\n",
        );
        let t = read_imu_csv(f.path(), &["ref"], &["absent"]).unwrap();
        assert_eq!(t.rows.len(), 3);
        assert_eq!(t.rows[2].gyro_rad_s, [0.1, 0.2, 0.3]);
        assert_eq!(t.extra("ref").unwrap(), &[Some(1.0), None, None]);
        assert!(t.extra("absent").is_none());
        assert_eq!(t.skipped.bad_field.count, 2);
        assert_eq!(t.skipped.bad_field.first_lines, vec![3, 6]);
        assert_eq!(t.skipped.non_increasing_time.first_lines, vec![5]);
    }

    #[test]
    fn missing_column_names_file_and_column() {
        let f = file("t_s,gyr_x,gyr_y,gyr_z,acc_x,acc_y\n0,0,0,0,0,0\n");
        let e = read_imu_csv(f.path(), &[], &[]).unwrap_err();
        let msg = e.to_string();
        assert!(
            matches!(e, ImuCsvError::MissingColumn { ref column, .. } if column == "acc_z"),
            "{msg}"
        );
        assert!(msg.contains("acc_z") && msg.contains(&f.path().display().to_string()));
    }

    #[test]
    fn values_that_overflow_after_the_unit_scale_are_bad_fields() {
        let h = "t_s,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z\n";
        let f = file(&format!("{h}0,0,0,0,0,0,3e38\n0.01,0,0,0,0,0,1\n"));
        let layout = ImuLayout {
            accel_scale: 9.81,
            ..ImuLayout::GRAVCAL
        };
        let t = read_imu_csv_with(f.path(), &layout, &[], &[]).unwrap();
        assert_eq!(t.rows.len(), 1);
        assert_eq!(t.skipped.bad_field.count, 1);
        assert!(t.rows[0].accel_m_s2.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn empty_ragged_and_duplicate_files_are_errors() {
        let e = read_imu_csv(file("").path(), &[], &[]).unwrap_err();
        assert!(matches!(e, ImuCsvError::Empty { .. }), "{e}");
        let h = "t_s,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z\n";
        let e = read_imu_csv(file(h).path(), &[], &[]).unwrap_err();
        assert!(matches!(e, ImuCsvError::NoRows { .. }), "{e}");
        let e = read_imu_csv(file(&format!("{h}0,0,0\n")).path(), &[], &[]).unwrap_err();
        assert!(matches!(e, ImuCsvError::Csv { line: 2, .. }), "{e}");
        let e = read_imu_csv(file("t_s,t_s,gyr_x\n").path(), &[], &[]).unwrap_err();
        assert!(matches!(e, ImuCsvError::DuplicateColumn { .. }), "{e}");
        let e = read_imu_csv(Path::new("/nonexistent/x.csv"), &[], &[]).unwrap_err();
        assert!(matches!(e, ImuCsvError::Io { .. }), "{e}");
    }
}
