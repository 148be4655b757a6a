//! S² geometry on `[B, 3]` tensors, the differentiable twin of `gravcal_nostd::geometry`.
//!
//! - [`apply_correction`] is `normalize(R_y(δy) R_x(δx) g)` with the same matrices as
//!   `geometry::rot_x` (`[1 0 0; 0 c −s; 0 s c]`) and `geometry::rot_y` (`[c 0 s; 0 1 0; −s 0 c]`).
//! - [`angle`] is `atan2(|a×b|, a·b)` with `|a×b| = sqrt(|a×b|² + ε²)`, `ε = 1e-6`: the gradient
//!   stays finite at 0° (where `d|v|/dv` is undefined) and at 180° (where `d acos/dx` is
//!   infinite); the bias it adds is below 1e-6 rad.

use burn::prelude::*;

/// Squared-norm floor of [`normalize`] (a direction shorter than 1e-6 is not one).
pub const NORM_EPS2: f32 = 1e-12;
/// Squared floor of `|a×b|` in [`angle`].
pub const CROSS_EPS2: f32 = 1e-12;

/// Column `i` of `[B, 3]` as `[B, 1]`.
pub fn col(v: &Tensor<2>, i: usize) -> Tensor<2> {
    v.clone().narrow(1, i, 1)
}

/// Row-wise dot product of `[B, 3]` tensors, `[B, 1]`.
pub fn dot(a: Tensor<2>, b: Tensor<2>) -> Tensor<2> {
    (a * b).sum_dim(1)
}

/// `v / sqrt(|v|² + 1e-12)` row-wise.
pub fn normalize(v: Tensor<2>) -> Tensor<2> {
    let n = v
        .clone()
        .powi_scalar(2)
        .sum_dim(1)
        .add_scalar(NORM_EPS2)
        .sqrt();
    v / n
}

/// `normalize(R_y(δy) R_x(δx) g)`; `g` `[B, 3]`, angles `[B, 1]` in radians.
pub fn apply_correction(g: Tensor<2>, delta_x: Tensor<2>, delta_y: Tensor<2>) -> Tensor<2> {
    let (x, y, z) = (col(&g, 0), col(&g, 1), col(&g, 2));
    let (c1, s1) = (delta_x.clone().cos(), delta_x.sin());
    // R_x: (x, c·y − s·z, s·y + c·z)
    let uy = c1.clone() * y.clone() - s1.clone() * z.clone();
    let uz = s1 * y + c1 * z;
    let (c2, s2) = (delta_y.clone().cos(), delta_y.sin());
    // R_y: (c·x + s·z, y, −s·x + c·z)
    let wx = c2.clone() * x.clone() + s2.clone() * uz.clone();
    let wz = c2 * uz - s2 * x;
    normalize(Tensor::cat(vec![wx, uy, wz], 1))
}

/// Angle between the rows of `a` and `b` (unit vectors), radians, `[B, 1]`.
pub fn angle(a: Tensor<2>, b: Tensor<2>) -> Tensor<2> {
    let cross = a.clone().cross(b.clone(), 1);
    let s = cross
        .powi_scalar(2)
        .sum_dim(1)
        .add_scalar(CROSS_EPS2)
        .sqrt();
    s.atan2(dot(a, b))
}
