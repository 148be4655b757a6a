//! Text output over semihosting (QEMU prints it on stdout).
use cortex_m_semihosting::hprintln;

/// Prints one line.
pub fn line(args: core::fmt::Arguments<'_>) {
    hprintln!("{}", args);
}
