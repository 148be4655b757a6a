//! A dense layer in the two layouts that meet here: burn's [`Linear`] (weight `[K, N]`, input
//! times weight) and the heads blob's `N×K` row-major rows (one output per row). Converting is a
//! transpose on the CPU, so the burn model and the blob hold the same numbers.

use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::TensorData;

/// A [`Linear`] `K → N` from `N×K` row-major weights and `N` biases.
pub fn linear_from_rows(k: usize, n: usize, rows: &[f32], bias: &[f32], device: &Device) -> Linear {
    debug_assert_eq!(rows.len(), n * k);
    debug_assert_eq!(bias.len(), n);
    let mut kn = vec![0.0f32; k * n];
    for o in 0..n {
        for i in 0..k {
            kn[i * n + o] = rows[o * k + i];
        }
    }
    let weight = Tensor::<2>::from_data(TensorData::new(kn, [k, n]), device);
    let b = Tensor::<1>::from_data(TensorData::new(bias.to_vec(), [n]), device);
    Linear {
        weight: Param::from_tensor(weight),
        bias: Some(Param::from_tensor(b)),
    }
}

/// The `N×K` row-major weights and `N` biases of a [`Linear`].
pub fn linear_to_rows(layer: &Linear) -> (Vec<f32>, Vec<f32>) {
    let w = layer.weight.val();
    let [k, n] = w.dims();
    let kn: Vec<f32> = w.into_data().try_to_vec::<f32>().unwrap_or_default();
    let mut rows = vec![0.0f32; n * k];
    for o in 0..n {
        for i in 0..k {
            rows[o * k + i] = kn.get(i * n + o).copied().unwrap_or(f32::NAN);
        }
    }
    let bias = match &layer.bias {
        Some(b) => b.val().into_data().try_to_vec::<f32>().unwrap_or_default(),
        None => vec![0.0; n],
    };
    (rows, bias)
}
