//! The two ARMv7E-M DSP instructions the int8 kernel uses (feature `arm-dsp`).
//!
//! Stable Rust has no intrinsics for them (`core::arch::arm`'s DSP intrinsics are unstable),
//! and LLVM does not form them from portable code. Measured on the whole C=1280 inference in
//! `firmware-example` (QEMU, M4): 3.74 instructions per MAC with the portable kernel, 2.42 with
//! these (the inner loop is 30 instructions per 4 inputs × 4 rows, 1.9 per MAC: 5 loads,
//! 10 SXTB16, 8 SMLAD, 4 reloads of spilled pointers, the loop). Only enable the feature
//! for cores with the DSP extension (Cortex-M4/M7, and M33/M55 built with it): elsewhere these
//! instructions are undefined.
#![allow(unsafe_code)]

/// `SXTB16` twice: bytes 0 and 2 of `w` as signed halfwords, then bytes 1 and 3.
#[inline(always)]
pub(crate) fn sxtb16_pair(w: u32) -> (u32, u32) {
    let (even, odd): (u32, u32);
    // SAFETY: register-only instructions; no memory, no stack, flags untouched.
    unsafe {
        core::arch::asm!(
            "sxtb16 {e}, {w}",
            "sxtb16 {o}, {w}, ror #8",
            w = in(reg) w,
            e = out(reg) even,
            o = lateout(reg) odd,
            options(pure, nomem, nostack, preserves_flags)
        );
    }
    (even, odd)
}

/// `SMLAD`: `acc + a.lo·b.lo + a.hi·b.hi` with signed halfwords. Sets the sticky Q flag on
/// overflow, which a validated blob rules out (see `blob`).
#[inline(always)]
pub(crate) fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    let r: i32;
    // SAFETY: a register-only instruction; no memory, no stack.
    unsafe {
        core::arch::asm!(
            "smlad {r}, {a}, {b}, {acc}",
            r = lateout(reg) r,
            a = in(reg) a,
            b = in(reg) b,
            acc = in(reg) acc,
            options(pure, nomem, nostack)
        );
    }
    r
}
