//! The few scalar functions the hot paths need, in one place so a target can swap in a faster
//! exact implementation (e.g. the Cortex-M4F's `vsqrt.f32`) without touching the algorithms.

/// Square root of an `f32` (IEEE-754 correctly rounded on every target).
#[inline(always)]
pub(crate) fn sqrtf(x: f32) -> f32 {
    libm::sqrtf(x)
}
