//! Output over semihosting: plain text (default) or defmt frames (feature `defmt`).
//!
//! With `defmt`, the lines built from `core::fmt` (checks, measurements, failures) travel as
//! `{=str}` arguments, so `defmt-print` shows exactly the plain-text lines; the per-frame line
//! is a native defmt message ([`frame`]): its format string is interned in the ELF and only the
//! numbers cross the link.

/// Prints one line.
#[cfg(not(feature = "defmt"))]
pub fn line(args: core::fmt::Arguments<'_>) {
    cortex_m_semihosting::hprintln!("{}", args);
}

/// Prints one line (formatted into a buffer, sent as a defmt `{=str}`; cut at 256 bytes).
#[cfg(feature = "defmt")]
pub fn line(args: core::fmt::Arguments<'_>) {
    use defmt_semihosting as _;
    struct Buf {
        b: [u8; 256],
        n: usize,
    }
    impl core::fmt::Write for Buf {
        fn write_str(&mut self, s: &str) -> core::fmt::Result {
            for &c in s.as_bytes() {
                if self.n < self.b.len() {
                    self.b[self.n] = c;
                    self.n += 1;
                }
            }
            Ok(())
        }
    }
    let mut buf = Buf { b: [0; 256], n: 0 };
    let _ = core::fmt::write(&mut buf, args);
    // Cutting may split a UTF-8 sequence: keep the valid prefix.
    let s = match core::str::from_utf8(&buf.b[..buf.n]) {
        Ok(s) => s,
        Err(e) => core::str::from_utf8(&buf.b[..e.valid_up_to()]).unwrap_or(""),
    };
    defmt::println!("{=str}", s);
}

/// The per-frame result line.
pub fn frame(frame: usize, imu: usize, tau: f32, dx: f32, dy: f32, g: [f32; 3]) {
    #[cfg(not(feature = "defmt"))]
    line(format_args!(
        "frame {frame} imu {imu} tau {tau:.6} dx {dx:.6} dy {dy:.6} g_cam ({:.6}, {:.6}, {:.6}) bits {:08x} {:08x} {:08x}",
        g[0],
        g[1],
        g[2],
        g[0].to_bits(),
        g[1].to_bits(),
        g[2].to_bits()
    ));
    #[cfg(feature = "defmt")]
    defmt::println!(
        "frame {=usize} imu {=usize} tau {=f32} dx {=f32} dy {=f32} g_cam ({=f32}, {=f32}, {=f32}) bits {=u32:08x} {=u32:08x} {=u32:08x}",
        frame,
        imu,
        tau,
        dx,
        dy,
        g[0],
        g[1],
        g[2],
        g[0].to_bits(),
        g[1].to_bits(),
        g[2].to_bits()
    );
}
