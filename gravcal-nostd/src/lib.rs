//! GravCal's embedded core: everything that must run on a microcontroller.
//!
//! `#![no_std]`, no allocation, no `unsafe`. One module per concept of the paper:
//!
//! | module | what |
//! |---|---|
//! | [`geometry`] | unit vectors on S², angular error, `R_x`/`R_y`, the residual correction, tilt, camera-frame permutation, quaternion helpers |
//! | [`mahony`] | the Mahony explicit complementary filter that produces the IMU gravity prior |
//! | [`procrustes`] | streaming Orthogonal Procrustes (Kabsch) for `R_imu→cam` |
//! | `sim` (feature `sim`) | a deterministic, seeded IMU stream simulator |
//!
//! Vectors and rotations are nalgebra types (`no_std`, `libm` math): users of nalgebra on the
//! host get them without conversion, and the firmware pays nothing for the interop.
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod geometry;
pub mod mahony;
mod math;
pub mod procrustes;
#[cfg(feature = "sim")]
pub mod sim;

pub use nalgebra;
