//! Per-feature operations over every row of an activation, written as matrix products with a
//! vector of ones.
//!
//! candle computes the gradient of a broadcast (a bias added to every row, BatchNorm's mean and
//! scale) by summing over the leading axes element by element. On the CNN's (batch, 102, 207)
//! activations that was most of an epoch; the gradient of a product with ones is one gemm.

use candle_core::{Result, Tensor};

/// `v` (C values) repeated as `n` rows: (n, C).
fn repeated(v: &Tensor, n: usize) -> Result<Tensor> {
    let c = v.elem_count();
    Tensor::ones((n, 1), v.dtype(), v.device())?.matmul(&v.reshape((1, c))?)
}

/// `op` of `x` (…, C) and `v` (C) repeated for every row of `x`.
fn per_row(
    x: &Tensor,
    v: &Tensor,
    op: impl Fn(&Tensor, &Tensor) -> Result<Tensor>,
) -> Result<Tensor> {
    let dims = x.dims();
    let flat = x.reshape(((), v.elem_count()))?;
    op(&flat, &repeated(v, flat.dim(0)?)?)?.reshape(dims)
}

/// `x` (…, C) with `v` (C) added to every row.
pub fn add(x: &Tensor, v: &Tensor) -> Result<Tensor> {
    per_row(x, v, Tensor::add)
}

/// `x` (…, C) with every row multiplied by `v` (C), feature by feature.
pub fn mul(x: &Tensor, v: &Tensor) -> Result<Tensor> {
    per_row(x, v, Tensor::mul)
}

/// The mean of the rows of `x` (n, C): (C).
pub fn mean(x: &Tensor) -> Result<Tensor> {
    let n = x.dim(0)?;
    let sum = Tensor::ones((1, n), x.dtype(), x.device())?.matmul(x)?;
    (sum / n as f64)?.squeeze(0)
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Var};

    use super::*;

    /// The ops and their gradients equal candle's broadcasts and reductions.
    #[test]
    fn match_the_broadcasts_and_their_gradients() {
        let dev = Device::Cpu;
        let mut rng = crate::data::Rng::new(11);
        let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.uniform() - 0.5).collect() };
        let x = Var::from_vec(draw(4 * 5 * 3), (4, 5, 3), &dev).unwrap();
        let v = Var::from_vec(draw(3), 3, &dev).unwrap();
        let w = Tensor::from_vec(draw(4 * 5 * 3), (4, 5, 3), &dev).unwrap();
        let ours = {
            let y = mul(&add(x.as_tensor(), v.as_tensor()).unwrap(), v.as_tensor()).unwrap();
            let m = mean(&y.reshape((20, 3)).unwrap()).unwrap();
            (y.mul(&w).unwrap().sum_all().unwrap() + m.sqr().unwrap().sum_all().unwrap()).unwrap()
        };
        let candle = {
            let y = x
                .as_tensor()
                .broadcast_add(v.as_tensor())
                .unwrap()
                .broadcast_mul(v.as_tensor())
                .unwrap();
            let m = y.reshape((20, 3)).unwrap().mean_keepdim(0).unwrap();
            (y.mul(&w).unwrap().sum_all().unwrap() + m.sqr().unwrap().sum_all().unwrap()).unwrap()
        };
        let close = |a: &Tensor, b: &Tensor| {
            let (a, b) = (
                a.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                b.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            );
            assert_eq!(a.len(), b.len());
            for (p, q) in a.iter().zip(&b) {
                assert!((p - q).abs() < 1e-5, "{p} against {q}");
            }
        };
        close(&ours, &candle);
        let (g1, g2) = (ours.backward().unwrap(), candle.backward().unwrap());
        for var in [&x, &v] {
            close(g1.get(var).unwrap(), g2.get(var).unwrap());
        }
    }
}
