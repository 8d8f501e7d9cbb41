//! The scalar type the network is generic over: `f32` for training (fast
//! `sgemm`, vectorised rational `tanh`) and `f64` for gradient checks (same code,
//! `dgemm`, libm `tanh`).

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// Floating-point scalar used by [`crate::net::ActorCritic`].
pub trait Real:
    Copy
    + Send
    + Sync
    + Default
    + PartialOrd
    + Debug
    + 'static
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
{
    const ZERO: Self;
    const ONE: Self;
    fn from_f64(x: f64) -> Self;
    fn to_f64(self) -> f64;
    fn exp(self) -> Self;
    fn ln(self) -> Self;
    fn sqrt(self) -> Self;
    fn is_finite(self) -> bool;
    /// `x <- tanh(x)` element-wise.
    fn tanh_inplace(x: &mut [Self]);
    /// `C <- alpha * A * B + beta * C` with A (m x k), B (k x n), C (m x n) given by
    /// row and column strides. When `beta == 0`, C is not read.
    #[allow(clippy::too_many_arguments)]
    fn gemm(
        m: usize,
        k: usize,
        n: usize,
        alpha: Self,
        a: &[Self],
        rsa: usize,
        csa: usize,
        b: &[Self],
        rsb: usize,
        csb: usize,
        beta: Self,
        c: &mut [Self],
        rsc: usize,
        csc: usize,
    );
}

/// Largest index touched by a strided m x n view, plus one (0 for an empty view).
fn extent(m: usize, n: usize, rs: usize, cs: usize) -> usize {
    if m == 0 || n == 0 {
        0
    } else {
        (m - 1) * rs + (n - 1) * cs + 1
    }
}

macro_rules! check_gemm {
    ($m:expr, $k:expr, $n:expr, $a:expr, $rsa:expr, $csa:expr, $b:expr, $rsb:expr, $csb:expr, $c:expr, $rsc:expr, $csc:expr) => {
        assert!(extent($m, $k, $rsa, $csa) <= $a.len(), "gemm: A too short");
        assert!(extent($k, $n, $rsb, $csb) <= $b.len(), "gemm: B too short");
        assert!(extent($m, $n, $rsc, $csc) <= $c.len(), "gemm: C too short");
    };
}

/// Rational minimax approximation of tanh on [-7.9, 7.9] (the coefficients of
/// Eigen's `ptanh_float`); max abs error ~1e-7, saturates exactly to +-1 outside.
/// Written as a plain loop so LLVM vectorises it (division included); no `mul_add`,
/// which without compile-time FMA becomes a libm call.
#[inline]
#[allow(clippy::excessive_precision)]
fn tanh_f32_fast(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525_2e-3;
    const B2: f32 = 2.268_434_6e-3;
    const B4: f32 = 1.185_347e-4;
    const B6: f32 = 1.198_258_4e-6;
    let x = x.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let mut p = A13;
    p = p * x2 + A11;
    p = p * x2 + A9;
    p = p * x2 + A7;
    p = p * x2 + A5;
    p = p * x2 + A3;
    p = p * x2 + A1;
    p *= x;
    let mut q = B6;
    q = q * x2 + B4;
    q = q * x2 + B2;
    q = q * x2 + B0;
    p / q
}

/// The two impls differ only in the type, the tanh and the gemm kernel.
macro_rules! impl_real {
    ($t:ident, $tanh:expr, $gemm:path) => {
        impl Real for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            #[inline]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline]
            fn exp(self) -> Self {
                $t::exp(self)
            }
            #[inline]
            fn ln(self) -> Self {
                $t::ln(self)
            }
            #[inline]
            fn sqrt(self) -> Self {
                $t::sqrt(self)
            }
            #[inline]
            fn is_finite(self) -> bool {
                $t::is_finite(self)
            }
            fn tanh_inplace(x: &mut [Self]) {
                for v in x.iter_mut() {
                    *v = $tanh(*v);
                }
            }
            fn gemm(
                m: usize,
                k: usize,
                n: usize,
                alpha: Self,
                a: &[Self],
                rsa: usize,
                csa: usize,
                b: &[Self],
                rsb: usize,
                csb: usize,
                beta: Self,
                c: &mut [Self],
                rsc: usize,
                csc: usize,
            ) {
                check_gemm!(m, k, n, a, rsa, csa, b, rsb, csb, c, rsc, csc);
                // SAFETY: the extents of all three strided views were checked above.
                unsafe {
                    $gemm(
                        m,
                        k,
                        n,
                        alpha,
                        a.as_ptr(),
                        rsa as isize,
                        csa as isize,
                        b.as_ptr(),
                        rsb as isize,
                        csb as isize,
                        beta,
                        c.as_mut_ptr(),
                        rsc as isize,
                        csc as isize,
                    )
                }
            }
        }
    };
}

impl_real!(f32, tanh_f32_fast, matrixmultiply::sgemm);
impl_real!(f64, f64::tanh, matrixmultiply::dgemm);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_tanh_matches_libm() {
        let mut xs: Vec<f32> = (-20_000..=20_000).map(|i| i as f32 * 1e-3).collect();
        xs.extend([1e-30, -1e-30, 0.0, 50.0, -50.0, f32::MAX, f32::MIN]);
        let mut ys = xs.clone();
        f32::tanh_inplace(&mut ys);
        for (x, y) in xs.iter().zip(&ys) {
            let exact = (*x as f64).tanh();
            assert!((*y as f64 - exact).abs() < 5e-7, "tanh({x}) = {y}, exact {exact}");
            assert!(y.abs() <= 1.0);
        }
    }

    #[test]
    fn gemm_matches_naive_with_strides() {
        // A (2x3) row-major, B^T given as (2 x 3) row-major -> B is 3x2 with strides (1, 3).
        let a = [1.0f64, 2.0, 3.0, 4.0, 5.0, 6.0];
        let bt = [7.0f64, 8.0, 9.0, 10.0, 11.0, 12.0];
        let mut c = [1.0f64; 4];
        f64::gemm(2, 3, 2, 1.0, &a, 3, 1, &bt, 1, 3, 0.0, &mut c, 2, 1);
        // row0: [1,2,3].[7,8,9]=50, [1,2,3].[10,11,12]=68 ; row1: 122, 167
        assert_eq!(c, [50.0, 68.0, 122.0, 167.0]);
        let a32: Vec<f32> = a.iter().map(|&v| v as f32).collect();
        let bt32: Vec<f32> = bt.iter().map(|&v| v as f32).collect();
        let mut c32 = [1.0f32; 4];
        f32::gemm(2, 3, 2, 2.0, &a32, 3, 1, &bt32, 1, 3, 1.0, &mut c32, 2, 1);
        assert_eq!(c32, [101.0, 137.0, 245.0, 335.0]);
    }
}
