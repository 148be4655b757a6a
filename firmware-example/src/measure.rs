//! Measurements: executed instructions (SysTick under `qemu -icount shift=0`), stack
//! high-water mark (painted stack), and section sizes from the linker's symbols.
//!
//! Under `-icount shift=0` QEMU executes one instruction per nanosecond of virtual time, and
//! SysTick (core clock, 168 MHz on netduinoplus2) counts virtual time, so ticks × 1e9/168e6 is
//! the number of instructions. The factor is not assumed: [`InstrCounter::calibrate`] times a
//! loop of known length. On silicon the same SysTick counts *cycles*, which is what a
//! 168 MHz STM32F405 would take; instructions ≠ cycles (flash wait states, multi-cycle loads,
//! FPU latencies), so the QEMU numbers are a lower bound on cycles.

use cortex_m::peripheral::SYST;
use cortex_m::peripheral::syst::SystClkSource;

const RELOAD: u32 = 0x00FF_FFFF;

/// A free-running SysTick.
pub struct InstrCounter {
    _syst: SYST,
    /// Instructions per SysTick tick (calibrated).
    pub instr_per_tick: f32,
    /// Ticks the measurement itself costs (two reads), subtracted.
    overhead_ticks: u32,
}

impl InstrCounter {
    /// Starts SysTick at the core clock with the largest reload.
    pub fn new(mut syst: SYST) -> Self {
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(RELOAD);
        syst.clear_current();
        syst.enable_counter();
        InstrCounter {
            _syst: syst,
            instr_per_tick: 1.0,
            overhead_ticks: 0,
        }
    }

    /// Current counter (counts down).
    #[inline(always)]
    pub fn now(&self) -> u32 {
        SYST::get_current()
    }

    /// Ticks elapsed since `start` (one wrap at most: < 2^24 ticks ≈ 100 M instructions).
    #[inline(always)]
    pub fn ticks_since(&self, start: u32) -> u32 {
        start.wrapping_sub(self.now()) & RELOAD
    }

    /// Times `f`, returning its instruction count (overhead removed).
    #[inline(always)]
    pub fn instructions<R>(&self, f: impl FnOnce() -> R) -> (R, f32) {
        let t0 = self.now();
        let r = f();
        let t = self.ticks_since(t0).saturating_sub(self.overhead_ticks);
        (r, t as f32 * self.instr_per_tick)
    }

    /// Calibrates instructions per tick with a loop of exactly `2 · n` instructions (`subs`,
    /// `bne`), and the measurement overhead with an empty measurement. Returns
    /// `(instr_per_tick, overhead_ticks)`.
    pub fn calibrate(&mut self) -> (f32, u32) {
        let t0 = self.now();
        let t = self.ticks_since(t0);
        self.overhead_ticks = t;
        let n: u32 = 1_000_000;
        let t0 = self.now();
        // SAFETY: a register-only countdown loop; no memory, no stack.
        unsafe {
            core::arch::asm!(
                "2:",
                "subs {0}, #1",
                "bne 2b",
                inout(reg) n => _,
                options(nomem, nostack)
            );
        }
        let t = self.ticks_since(t0).saturating_sub(self.overhead_ticks);
        self.instr_per_tick = (2 * n) as f32 / t as f32;
        (self.instr_per_tick, self.overhead_ticks)
    }
}

unsafe extern "C" {
    static mut __sheap: u32;
    static _stack_start: u32;
    static __stext: u32;
    static __etext: u32;
    static __srodata: u32;
    static __erodata: u32;
    static __sdata: u32;
    static __edata: u32;
    static __sbss: u32;
    static __ebss: u32;
}

const PAINT: u32 = 0xDEAD_BEEF;

/// Stack region, addresses.
fn stack_bounds() -> (usize, usize) {
    (
        &raw const __sheap as usize,
        &raw const _stack_start as usize,
    )
}

/// Paints the unused stack (from the end of .bss up to 256 bytes below the current stack
/// pointer) with a pattern. Call first thing in `main`.
#[inline(never)]
pub fn paint_stack() {
    let (bottom, _) = stack_bounds();
    let sp = cortex_m::register::msp::read() as usize - 256;
    let mut p = bottom;
    while p < sp {
        // SAFETY: [bottom, sp) is RAM above .bss/.uninit and below the live stack frames.
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Bytes of stack ever used: from the top of RAM down to the lowest overwritten paint word.
pub fn stack_high_water() -> usize {
    let (bottom, top) = stack_bounds();
    let mut p = bottom;
    // SAFETY: reads of RAM inside the stack region.
    while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
        p += 4;
    }
    top - p
}

/// Size of the stack region (RAM left after .data and .bss).
pub fn stack_size() -> usize {
    let (bottom, top) = stack_bounds();
    top - bottom
}

/// Section sizes in bytes from the linker symbols: `.text`, `.rodata`, `.data`, `.bss`.
pub fn section_sizes() -> [usize; 4] {
    let d = |a: *const u32, b: *const u32| b as usize - a as usize;
    [
        d(&raw const __stext, &raw const __etext),
        d(&raw const __srodata, &raw const __erodata),
        d(&raw const __sdata, &raw const __edata),
        d(&raw const __sbss, &raw const __ebss),
    ]
}
