//! The ARMv7E-M DSP instructions the int8 kernel uses (feature `arm-dsp`).
//!
//! Stable Rust has no intrinsics for them (`core::arch::arm`'s DSP intrinsics are unstable),
//! and LLVM does not form them from portable code. Measured on the trained C=1280 heads in
//! `firmware-example` (QEMU, M4; 574 688 MACs): 2.30 instructions per MAC with the wrappers
//! `sxtb16_pair` / `smlad` in the portable-shaped loop (30 instructions per 4 inputs × 4 rows:
//! 5 loads, 10 SXTB16, 8 SMLAD, 4 reloads of spilled pointers, the loop), 2.02 with the
//! hand-scheduled loop [`dot4_pairs`] (53 per 8 inputs × 4 rows; the portable kernel without
//! DSP instructions: 3.74 on the synthetic heads). Only enable the feature for cores with the
//! DSP extension (Cortex-M4/M7, and M33/M55 built with it): elsewhere these instructions are
//! undefined.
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

/// One `SXTB16` pair and two `SMLAD`s per row and 4-byte chunk, as a macro so the loop below
/// reads as what it is.
macro_rules! row_chunk {
    ($load:literal, $acc:literal) => {
        concat!(
            $load,
            "\n",
            "sxtb16 {u}, {t}, ror #8\n",
            "sxtb16 {t}, {t}\n",
            "smlad {",
            $acc,
            "}, {t}, {xe}, {",
            $acc,
            "}\n",
            "smlad {",
            $acc,
            "}, {u}, {xo}, {",
            $acc,
            "}\n",
        )
    };
}

/// One 4-byte chunk of the input against the four rows: unpack the input, [`row_chunk`] per
/// row, advance the row pointers (the input pointer advances with its load).
macro_rules! four_rows_chunk {
    () => {
        concat!(
            "ldr {t}, [{x}], #4\n",
            "sxtb16 {xo}, {t}, ror #8\n",
            "sxtb16 {xe}, {t}\n",
            row_chunk!("ldr {t}, [{p01}]", "a0"),
            row_chunk!("ldr {t}, [{p01}, {k}]", "a1"),
            row_chunk!("ldr {t}, [{p23}]", "a2"),
            row_chunk!("ldr {t}, [{p23}, {k}]", "a3"),
            "adds {p01}, #4\n",
            "adds {p23}, #4\n",
        )
    };
}

/// Rows `o01`, `o01 + 1`, `o23`, `o23 + 1` of the row-major int8 matrix `w` (`k` columns)
/// against the int8 vector `x` (`k` values): one hand-scheduled loop over two 4-byte chunks per
/// pass. The portable-shaped kernel (`heads::dot4_i8`) keeps four row pointers, which with the
/// accumulators and the unpacked input exhaust the M4's registers (4 reloads per chunk, 30
/// instructions per 4 inputs × 4 rows); here rows 1 and 3 are addressed as rows 0 and 2 plus
/// the row stride, and the loop end lives on the stack: 12 registers, 53 instructions per
/// 8 inputs × 4 rows. Integer sums are exact, so the result equals the portable kernel's bit
/// for bit. `None` (the caller falls back to the portable kernel) unless `k` is a positive
/// multiple of 8, `x` has `k` values and the four rows lie inside `w`.
#[inline(always)]
pub(crate) fn dot4_pairs(w: &[u8], k: usize, o01: usize, o23: usize, x: &[i8]) -> Option<[i32; 4]> {
    if k == 0 || !k.is_multiple_of(8) || x.len() != k {
        return None;
    }
    let end01 = o01.checked_add(2)?.checked_mul(k)?;
    let end23 = o23.checked_add(2)?.checked_mul(k)?;
    if end01 > w.len() || end23 > w.len() {
        return None;
    }
    let p01 = w[o01 * k..].as_ptr();
    let p23 = w[o23 * k..].as_ptr();
    let xp = x.as_ptr();
    let end = xp.wrapping_add(k);
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    // SAFETY: the loop reads `x[0..k]` and bytes `[0, k)` and `[k, 2k)` from `p01` and `p23`,
    // all checked in bounds above (rows `o01 + 1` and `o23 + 1` end at `end01`, `end23` ≤
    // `w.len()`); word loads may be unaligned, which the M4 allows for LDR. It pushes one word
    // (the loop end) and pops it before leaving; it writes no other memory. The Q flag that
    // SMLAD can set is unreachable for a validated blob (see `blob`).
    unsafe {
        core::arch::asm!(
            "push {{{t}}}",
            "2:",
            four_rows_chunk!(),
            four_rows_chunk!(),
            "ldr {t}, [sp]",
            "cmp {x}, {t}",
            "bne 2b",
            "add sp, #4",
            x = inout(reg) xp => _,
            p01 = inout(reg) p01 => _,
            p23 = inout(reg) p23 => _,
            k = in(reg) k,
            t = inout(reg) end => _,
            xe = out(reg) _,
            xo = out(reg) _,
            u = out(reg) _,
            a0 = inout(reg) a0,
            a1 = inout(reg) a1,
            a2 = inout(reg) a2,
            a3 = inout(reg) a3,
        );
    }
    Some([a0, a1, a2, a3])
}
