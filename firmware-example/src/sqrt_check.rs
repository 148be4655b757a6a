//! Square root on the Cortex-M4F: `libm::sqrtf` (portable software, what gravcal-nostd's
//! `math::sqrtf` calls by default) against the FPU's `vsqrt.f32`, measured, and checked
//! bit-identical over a sweep of inputs (both are IEEE-754 correctly rounded, so they must be).
use crate::measure::InstrCounter;
use crate::out;

#[inline(always)]
fn vsqrt(x: f32) -> f32 {
    let r: u32;
    // rustc (1.95) refuses the `sreg` operand class on this target (it wants the `vfp2`
    // feature, which would also claim double precision the M4 lacks), so the value goes
    // through a core register and s15, which the asm saves and restores itself.
    // SAFETY: registers only; s15 is restored; no memory, no stack; only FPSCR's cumulative
    // exception bits change.
    unsafe {
        core::arch::asm!(
            "vmov {save}, s15",
            "vmov s15, {x}",
            "vsqrt.f32 s15, s15",
            "vmov {r}, s15",
            "vmov s15, {save}",
            x = in(reg) x.to_bits(),
            r = out(reg) r,
            save = out(reg) _,
            options(pure, nomem, nostack, preserves_flags)
        );
    }
    f32::from_bits(r)
}

/// Measures both and checks they agree; prints one line each.
pub fn run(counter: &InstrCounter) {
    const N: u32 = 256;
    let inputs = |i: u32| 0.01 + i as f32 * 0.37;
    let (s1, n_libm) = counter.instructions(|| {
        let mut s = 0.0f32;
        for i in 0..N {
            s += libm::sqrtf(core::hint::black_box(inputs(i)));
        }
        s
    });
    let (s2, n_hw) = counter.instructions(|| {
        let mut s = 0.0f32;
        for i in 0..N {
            s += vsqrt(core::hint::black_box(inputs(i)));
        }
        s
    });
    // Bit patterns from 0 to +inf in steps, plus specials: subnormals, normals, huge.
    let mut mismatches = 0u32;
    let mut checked = 0u32;
    let mut bits = 0u32;
    while bits < 0x7F80_0000 {
        let x = f32::from_bits(bits);
        if libm::sqrtf(x).to_bits() != vsqrt(x).to_bits() {
            mismatches += 1;
        }
        checked += 1;
        bits += 0x0000_7FF1;
    }
    for x in [
        0.0f32,
        -0.0,
        f32::INFINITY,
        f32::MIN_POSITIVE,
        1.0,
        4.0,
        2.0,
    ] {
        checked += 1;
        if libm::sqrtf(x).to_bits() != vsqrt(x).to_bits() {
            mismatches += 1;
        }
    }
    out::line(format_args!(
        "measure sqrt: libm::sqrtf {:.1} instructions/call, vsqrt.f32 {:.1} (loops of {N}, loop overhead included; sums {:08x} {:08x}); bit-identical on {}/{} inputs",
        n_libm / N as f32,
        n_hw / N as f32,
        s1.to_bits(),
        s2.to_bits(),
        checked - mismatches,
        checked
    ));
    if mismatches > 0 || s1.to_bits() != s2.to_bits() {
        crate::fail(format_args!(
            "vsqrt and libm::sqrtf differ on {mismatches} inputs"
        ));
    }
}
