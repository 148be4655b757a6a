//! The few scalar functions the hot paths need, in one place so a target can swap in a faster
//! exact implementation (e.g. the Cortex-M4F's `vsqrt.f32`) without touching the algorithms.
//!
//! # Square root
//! Stable Rust 1.95 has no `f32::sqrt` in `core` (it is `std`-only; `core::f32::math` is
//! unstable), and `libm` has no ARM-specific path, so on a Cortex-M4F `libm::sqrtf` is portable
//! software: measured under QEMU, about 51 instructions a call against 1 for the FPU's
//! `vsqrt.f32` (plus register moves; `firmware-example`'s `measure sqrt` line). Mahony takes two
//! per update. Both are IEEE-754 correctly rounded, so they return the same bits (the firmware
//! checks 65 317 inputs from 0 to +∞ and the specials, and its host golden check stays
//! bit-exact with either).
//!
//! The feature **`hw-sqrt`** switches to `vsqrt.f32` on ARM hard-float targets (`target_abi =
//! "eabihf"`: every such target has a VFP with it). It is the only `unsafe` in the crate: one
//! `asm!` block on registers, which is why the crate is `forbid(unsafe_code)` without the
//! feature and `deny(unsafe_code)` with it. micromath's `sqrt` is an approximation, not an
//! option for a bit-exact prior. Everywhere else `libm::sqrtf` is used (on x86-64 it already
//! compiles to `sqrtss`).

/// Square root of an `f32` (IEEE-754 correctly rounded on every target).
#[cfg(not(all(feature = "hw-sqrt", target_arch = "arm", target_abi = "eabihf")))]
#[inline(always)]
pub(crate) fn sqrtf(x: f32) -> f32 {
    libm::sqrtf(x)
}

/// Square root of an `f32` with the FPU's `vsqrt.f32` (IEEE-754 correctly rounded).
#[cfg(all(feature = "hw-sqrt", target_arch = "arm", target_abi = "eabihf"))]
#[inline(always)]
#[allow(unsafe_code)]
pub(crate) fn sqrtf(x: f32) -> f32 {
    let r: u32;
    // rustc 1.95 refuses the `sreg` operand class on thumbv7em-none-eabihf (it asks for the
    // `vfp2` feature, which would also claim double precision the M4 lacks), so the value goes
    // through a core register and s15, declared clobbered.
    // SAFETY: register-only instructions of the target's FPU; no memory, no stack; only
    // FPSCR's cumulative exception bits change (an invalid-operation flag for x < 0).
    unsafe {
        core::arch::asm!(
            "vmov s15, {x}",
            "vsqrt.f32 s15, s15",
            "vmov {r}, s15",
            x = in(reg) x.to_bits(),
            r = out(reg) r,
            out("s15") _,
            options(pure, nomem, nostack, preserves_flags)
        );
    }
    f32::from_bits(r)
}

#[cfg(test)]
mod tests {
    #[test]
    fn sqrt_is_correctly_rounded_at_a_few_points() {
        assert_eq!(super::sqrtf(4.0), 2.0);
        assert_eq!(super::sqrtf(0.0).to_bits(), 0);
        assert_eq!(super::sqrtf(-0.0).to_bits(), (-0.0f32).to_bits());
        assert!(super::sqrtf(-1.0).is_nan());
        assert_eq!(super::sqrtf(2.0), core::f32::consts::SQRT_2);
    }
}
