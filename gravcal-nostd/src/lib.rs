//! GravCal's embedded core: everything that must run on a microcontroller.
//!
//! `#![no_std]`, no allocation, no `unsafe` (except `asm!` behind two opt-in features for
//! Cortex-M4F-class targets: `hw-sqrt`, the FPU's square root, see `math`; `arm-dsp`, the
//! int8 kernel with `SXTB16`/`SMLAD`, see `heads::dot4_i8`). One module per concept of the paper:
//!
//! | module | what |
//! |---|---|
//! | [`geometry`] | unit vectors on S², angular error, `R_x`/`R_y`, the residual correction, tilt, camera-frame permutation, quaternion helpers |
//! | [`mahony`] | the Mahony explicit complementary filter that produces the IMU gravity prior |
//! | [`procrustes`] | streaming Orthogonal Procrustes (Kabsch) for `R_imu→cam` |
//! | `sim` (feature `sim`) | a deterministic, seeded IMU stream simulator |
//! | [`blob`] | the weights-blob format of the heads (f32 / int8, CRC-32), zero-copy validating parser; writer behind feature `blob-writer` |
//! | [`heads`] | PriorMLP + FiLM, correction head (δx, δy, τ), image head, in f32 or int8 |
//! | [`fusion`] | gate fusion `g = normalize(τ g_img + (1−τ) g_corr)` |
//! | [`crc32`] | the blob's checksum |
//!
//! Vectors and rotations are nalgebra types (`no_std`, `libm` math): users of nalgebra on the
//! host get them without conversion, and the firmware pays nothing for the interop.
#![no_std]
// No unsafe anywhere, except the `asm!` of the opt-in `hw-sqrt` and `arm-dsp` features (see
// `math` and `dsp`): forbidden without them, denied (with one allowed module or function)
// with them.
#![cfg_attr(
    not(any(feature = "hw-sqrt", feature = "arm-dsp")),
    forbid(unsafe_code)
)]
#![cfg_attr(any(feature = "hw-sqrt", feature = "arm-dsp"), deny(unsafe_code))]
#![warn(missing_docs)]

pub mod blob;
pub mod crc32;
#[cfg(all(feature = "arm-dsp", target_arch = "arm"))]
mod dsp;
pub mod fusion;
#[doc(hidden)]
pub mod fuzz_entry;
pub mod geometry;
pub mod heads;
pub mod mahony;
mod math;
pub mod procrustes;
#[cfg(feature = "sim")]
pub mod sim;
#[cfg(test)]
mod test_support;

pub use nalgebra;
