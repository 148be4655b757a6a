//! The IMU gravity prior over a whole stream: the no_std Mahony filter driven by an [`ImuTable`],
//! and the `gravcal prior` output file.
//!
//! Time steps: sample *i* is integrated over `t_i − t_{i−1}` (the previous row, accepted or not),
//! so a rejected sample does not stretch the next step. The first row's step is the median step
//! of the stream (it only initialises the filter). A gap longer than `max_dt_s` makes that one
//! sample rejected (`BadDt`), after which the filter continues from its held state.
//!
//! Output rows exist only for accepted samples; rejected samples are counted by reason.

use std::io::Write;
use std::path::Path;

use gravcal_nostd::mahony::{Mahony, MahonySettings, SampleError};
use gravcal_nostd::nalgebra::Vector3;

use crate::imu_csv::ImuTable;

/// Header of the `gravcal prior` output.
pub const PRIOR_HEADER: &str =
    "t_s,qw,qx,qy,qz,g_x,g_y,g_z,bias_x,bias_y,bias_z,nongravity_ratio,flags";

/// The filter's output for one accepted sample. `g_body` is the unit gravity direction in the
/// IMU body frame; `flags` is [`gravcal_nostd::mahony::MahonyFlags::bits`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PriorRow {
    /// Index of the input row.
    pub index: usize,
    /// Time, s.
    pub t_s: f64,
    /// Orientation body → Z-up world, (w, x, y, z).
    pub q_wxyz: [f32; 4],
    /// Gravity direction, body frame.
    pub g_body: [f32; 3],
    /// Gyro-bias estimate, rad/s.
    pub bias_rad_s: [f32; 3],
    /// `|a|/g − 1`.
    pub nongravity_ratio: f32,
    /// Flag bits (1 initialising, 2 accel ignored, 4 recovering).
    pub flags: u8,
}

/// Samples rejected by the filter, by reason.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Rejections {
    /// (reason, count), only reasons that occurred.
    pub counts: Vec<(SampleError, usize)>,
}

impl Rejections {
    fn add(&mut self, e: SampleError) {
        match self.counts.iter_mut().find(|(r, _)| *r == e) {
            Some((_, n)) => *n += 1,
            None => self.counts.push((e, 1)),
        }
    }

    /// Total rejected samples.
    pub fn total(&self) -> usize {
        self.counts.iter().map(|(_, n)| n).sum()
    }
}

impl std::fmt::Display for Rejections {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.counts.is_empty() {
            return f.write_str("none");
        }
        let parts: Vec<String> = self
            .counts
            .iter()
            .map(|(e, n)| format!("{n} × {e}"))
            .collect();
        f.write_str(&parts.join("; "))
    }
}

/// The prior over a stream.
#[derive(Clone, Debug, Default)]
pub struct PriorRun {
    /// One row per accepted sample, in input order.
    pub rows: Vec<PriorRow>,
    /// What was rejected.
    pub rejected: Rejections,
}

/// Median time step of the table (s), or `None` with fewer than two rows.
pub fn median_dt(table: &ImuTable) -> Option<f64> {
    let mut d: Vec<f64> = table.rows.windows(2).map(|w| w[1].t_s - w[0].t_s).collect();
    if d.is_empty() {
        return None;
    }
    d.sort_by(f64::total_cmp);
    Some(d[d.len() / 2])
}

/// Runs the Mahony filter with `settings` over every row of `table`.
pub fn run_prior(table: &ImuTable, settings: MahonySettings) -> PriorRun {
    let mut filter = Mahony::new(settings);
    let first_dt = median_dt(table).unwrap_or(0.01) as f32;
    let mut run = PriorRun {
        rows: Vec::with_capacity(table.rows.len()),
        ..Default::default()
    };
    for (i, row) in table.rows.iter().enumerate() {
        let dt = if i == 0 {
            first_dt
        } else {
            (row.t_s - table.rows[i - 1].t_s) as f32
        };
        let g = Vector3::from(row.gyro_rad_s);
        let a = Vector3::from(row.accel_m_s2);
        match filter.update(&g, &a, dt) {
            Ok(o) => {
                let q = o.q_body_to_world;
                let gb = o.g_body();
                run.rows.push(PriorRow {
                    index: i,
                    t_s: row.t_s,
                    q_wxyz: [q.w, q.i, q.j, q.k],
                    g_body: [gb.x, gb.y, gb.z],
                    bias_rad_s: [
                        o.gyro_bias_rad_s.x,
                        o.gyro_bias_rad_s.y,
                        o.gyro_bias_rad_s.z,
                    ],
                    nongravity_ratio: o.nongravity_ratio,
                    flags: o.flags.bits(),
                });
            }
            Err(e) => run.rejected.add(e),
        }
    }
    run
}

/// Writes the prior as CSV ([`PRIOR_HEADER`]) atomically.
pub fn write_prior_csv(path: &Path, run: &PriorRun) -> std::io::Result<()> {
    crate::atomic::write_atomic(path, |w| {
        writeln!(w, "{PRIOR_HEADER}")?;
        for r in &run.rows {
            let [qw, qx, qy, qz] = r.q_wxyz;
            let [gx, gy, gz] = r.g_body;
            let [bx, by, bz] = r.bias_rad_s;
            writeln!(
                w,
                "{:.6},{qw:.7},{qx:.7},{qy:.7},{qz:.7},{gx:.7},{gy:.7},{gz:.7},{bx:.7},{by:.7},{bz:.7},{:.6},{}",
                r.t_s, r.nongravity_ratio, r.flags
            )?;
        }
        Ok(())
    })
}
