//! Branch-free f32 `sin_cos` and `exp` (Cephes polynomials) that inline and vectorise across
//! environments. Both are pure arithmetic, so a lane gives the same bits whether it runs in a
//! SIMD register or in a scalar remainder loop.

use crate::lanes::Real;

/// Round to nearest, ties to even, for |x| < 2^22, with two additions (no SSE4.1 needed, so it
/// vectorises on the x86-64 baseline too).
#[inline(always)]
pub(crate) fn round_even<R: Real>(x: R) -> R {
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23
    (x + R::splat(MAGIC)) - R::splat(MAGIC)
}

/// pi/2 split in three parts for Cody-Waite reduction (first two exact in few bits).
const PIO2_1: f32 = 1.570_312_5;
const PIO2_2: f32 = 4.837_513e-4;
const PIO2_3: f32 = 7.549_79e-8;

/// (sin x, cos x); absolute error below 2e-7 for |x| <= 100 (|x| < 6e6 for the reduction).
/// sin(0) = 0 and cos(0) = 1 exactly.
#[inline(always)]
pub(crate) fn sin_cos<R: Real>(x: R) -> (R, R) {
    let sp = R::splat;
    let k = round_even(x * sp(std::f32::consts::FRAC_2_PI));
    let r = ((x - k * sp(PIO2_1)) - k * sp(PIO2_2)) - k * sp(PIO2_3);
    let z = r * r;
    let s = r + r * z * (sp(-1.666_665_5e-1) + z * (sp(8.332_161e-3) + z * sp(-1.951_529_6e-4)));
    let c = sp(1.0) - sp(0.5) * z
        + z * z * (sp(4.166_664_6e-2) + z * (sp(-1.388_731_6e-3) + z * sp(2.443_315_7e-5)));
    let q = k.to_i();
    let swap = R::i_bit(q, 1);
    let (s0, c0) = (R::select(swap, c, s), R::select(swap, s, c));
    let sin = R::select(R::i_bit(q, 2), -s0, s0);
    let cos = R::select(R::i_bit(R::i_add(q, 1), 2), -c0, c0);
    (sin, cos)
}

/// e^x, relative error about 2e-7; inputs are clamped to [-87, 88].
#[inline(always)]
pub(crate) fn exp<R: Real>(x: R) -> R {
    let sp = R::splat;
    let x = x.max(sp(-87.0)).min(sp(88.0));
    let k = round_even(x * sp(std::f32::consts::LOG2_E));
    let r = (x - k * sp(0.693_359_4)) - k * sp(-2.121_944_4e-4);
    let p = ((((sp(1.987_569_1e-4) * r + sp(1.398_2e-3)) * r + sp(8.333_452e-3)) * r + sp(4.166_579_6e-2))
        * r
        + sp(1.666_666_5e-1))
        * r
        + sp(0.5);
    let y = p * r * r + r + sp(1.0);
    y * R::exp2i(k.to_i())
}

#[cfg(test)]
mod tests {
    #[test]
    fn sin_cos_and_exp_match_libm() {
        let mut worst = (0.0f64, 0.0f64);
        for k in -200_000..=200_000 {
            let x = k as f32 * 5e-5; // [-10, 10]
            let (s, c) = super::sin_cos::<f32>(x);
            let (xs, xc) = f64::from(x).sin_cos();
            worst.0 = worst.0.max((f64::from(s) - xs).abs());
            worst.1 = worst.1.max((f64::from(c) - xc).abs());
        }
        assert!(worst.0 < 2e-7 && worst.1 < 2e-7, "{worst:?}");
        assert_eq!(super::sin_cos::<f32>(0.0), (0.0, 1.0));
        let mut rel = 0.0f64;
        for k in -8000..=8000 {
            let x = k as f32 * 0.01; // [-80, 80]
            let e = f64::from(x).exp();
            rel = rel.max((f64::from(super::exp::<f32>(x)) - e).abs() / e);
        }
        assert!(rel < 3e-7, "{rel}");
        assert_eq!(super::exp::<f32>(0.0), 1.0);
    }
}
