//! One set of kernel sources for one environment (`f32`) and for eight at once (`F8`).
//!
//! `F8` is a plain `[f32; 8]` whose every operation is the scalar operation applied lane by
//! lane in a fixed-length loop: LLVM turns these into SIMD instructions (AVX2 inside the
//! batched step), and because each lane performs exactly the IEEE operations of the scalar
//! path, an environment gives the same bits whether it is stepped alone or in a group of 8.

// Fixed-length index loops are the point here: they are what LLVM turns into SIMD.
#![allow(clippy::needless_range_loop)]

use std::ops::{Add, Div, Mul, Neg, Sub};

/// Lane count of the wide type.
pub(crate) const W: usize = 8;

/// Arithmetic the kernels need, for a scalar or for eight lanes.
pub(crate) trait Real:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> + Neg<Output = Self>
{
    /// Integer lanes.
    type I: Copy;
    /// Boolean lanes.
    type M: Copy;
    fn splat(x: f32) -> Self;
    /// IEEE maxNum (NaN loses), like `f32::max`.
    fn max(self, o: Self) -> Self;
    fn min(self, o: Self) -> Self;
    fn sqrt(self) -> Self;
    fn lt(self, o: Self) -> Self::M;
    fn select(m: Self::M, a: Self, b: Self) -> Self;
    /// `x as i32` (saturating; NaN -> 0).
    fn to_i(self) -> Self::I;
    fn i_to_f(i: Self::I) -> Self;
    /// `i.max(lo).min(hi)`.
    fn i_clamp(i: Self::I, lo: i32, hi: i32) -> Self::I;
    /// `i * n + j`.
    fn i_mad(i: Self::I, n: i32, j: Self::I) -> Self::I;
    /// `i & m != 0`.
    fn i_bit(i: Self::I, m: i32) -> Self::M;
    /// `i + c`.
    fn i_add(i: Self::I, c: i32) -> Self::I;
    /// 2^k for integer k in [-126, 127].
    fn exp2i(k: Self::I) -> Self;
    /// `d[k + off]` for every lane.
    ///
    /// # Safety
    /// Every `k + off` must be a valid index into `d`.
    unsafe fn gather(d: &[f32], k: Self::I, off: usize) -> Self;
    /// Lanes `i..` of `s`.
    fn load(s: &[f32], i: usize) -> Self;
    fn store(self, s: &mut [f32], i: usize);
    /// `s[stride * (i + lane) + k]` for every lane.
    fn load_strided(s: &[f32], i: usize, stride: usize, k: usize) -> Self;
    /// `s[stride * (i + lane) + k] = self` for every lane.
    fn store_strided(self, s: &mut [f32], i: usize, stride: usize, k: usize);
    /// Lanes `i..` of an integer array, as floats.
    fn load_u32(s: &[u32], i: usize) -> Self;
}

impl Real for f32 {
    type I = i32;
    type M = bool;
    #[inline(always)]
    fn splat(x: f32) -> f32 {
        x
    }
    #[inline(always)]
    fn max(self, o: f32) -> f32 {
        f32::max(self, o)
    }
    #[inline(always)]
    fn min(self, o: f32) -> f32 {
        f32::min(self, o)
    }
    #[inline(always)]
    fn sqrt(self) -> f32 {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn lt(self, o: f32) -> bool {
        self < o
    }
    #[inline(always)]
    fn select(m: bool, a: f32, b: f32) -> f32 {
        if m { a } else { b }
    }
    #[inline(always)]
    fn to_i(self) -> i32 {
        self as i32
    }
    #[inline(always)]
    fn i_to_f(i: i32) -> f32 {
        i as f32
    }
    #[inline(always)]
    fn i_clamp(i: i32, lo: i32, hi: i32) -> i32 {
        i.max(lo).min(hi)
    }
    #[inline(always)]
    fn i_mad(i: i32, n: i32, j: i32) -> i32 {
        i * n + j
    }
    #[inline(always)]
    fn i_bit(i: i32, m: i32) -> bool {
        i & m != 0
    }
    #[inline(always)]
    fn exp2i(k: i32) -> f32 {
        f32::from_bits(((k + 127) << 23) as u32)
    }
    #[inline(always)]
    fn i_add(i: i32, c: i32) -> i32 {
        i.wrapping_add(c)
    }
    #[inline(always)]
    fn load(s: &[f32], i: usize) -> f32 {
        s[i]
    }
    #[inline(always)]
    fn store(self, s: &mut [f32], i: usize) {
        s[i] = self;
    }
    #[inline(always)]
    fn load_strided(s: &[f32], i: usize, stride: usize, k: usize) -> f32 {
        s[stride * i + k]
    }
    #[inline(always)]
    fn store_strided(self, s: &mut [f32], i: usize, stride: usize, k: usize) {
        s[stride * i + k] = self;
    }
    #[inline(always)]
    fn load_u32(s: &[u32], i: usize) -> f32 {
        s[i] as f32
    }
    #[inline(always)]
    unsafe fn gather(d: &[f32], k: i32, off: usize) -> f32 {
        debug_assert!((k as usize + off) < d.len());
        // SAFETY: the caller guarantees the index is in range.
        unsafe { *d.get_unchecked(k as usize + off) }
    }
}

/// Eight lanes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct F8(pub [f32; W]);

macro_rules! lanewise {
    ($a:expr, |$x:ident| $body:expr) => {{
        let a = $a;
        let mut out = [0.0f32; W];
        for l in 0..W {
            let $x = a[l];
            out[l] = $body;
        }
        F8(out)
    }};
}

macro_rules! binop {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for F8 {
            type Output = F8;
            #[inline(always)]
            fn $f(self, o: F8) -> F8 {
                let mut out = [0.0f32; W];
                for l in 0..W {
                    out[l] = self.0[l] $op o.0[l];
                }
                F8(out)
            }
        }
    };
}
binop!(Add, add, +);
binop!(Sub, sub, -);
binop!(Mul, mul, *);
binop!(Div, div, /);

impl Neg for F8 {
    type Output = F8;
    #[inline(always)]
    fn neg(self) -> F8 {
        lanewise!(self.0, |x| -x)
    }
}

impl Real for F8 {
    type I = [i32; W];
    type M = [bool; W];
    #[inline(always)]
    fn splat(x: f32) -> F8 {
        F8([x; W])
    }
    #[inline(always)]
    fn max(self, o: F8) -> F8 {
        let mut out = [0.0f32; W];
        for l in 0..W {
            out[l] = f32::max(self.0[l], o.0[l]);
        }
        F8(out)
    }
    #[inline(always)]
    fn min(self, o: F8) -> F8 {
        let mut out = [0.0f32; W];
        for l in 0..W {
            out[l] = f32::min(self.0[l], o.0[l]);
        }
        F8(out)
    }
    #[inline(always)]
    fn sqrt(self) -> F8 {
        lanewise!(self.0, |x| x.sqrt())
    }
    #[inline(always)]
    fn lt(self, o: F8) -> [bool; W] {
        let mut out = [false; W];
        for l in 0..W {
            out[l] = self.0[l] < o.0[l];
        }
        out
    }
    #[inline(always)]
    fn select(m: [bool; W], a: F8, b: F8) -> F8 {
        let mut out = [0.0f32; W];
        for l in 0..W {
            out[l] = if m[l] { a.0[l] } else { b.0[l] };
        }
        F8(out)
    }
    #[inline(always)]
    fn to_i(self) -> [i32; W] {
        let mut out = [0i32; W];
        for l in 0..W {
            out[l] = self.0[l] as i32;
        }
        out
    }
    #[inline(always)]
    fn i_to_f(i: [i32; W]) -> F8 {
        let mut out = [0.0f32; W];
        for l in 0..W {
            out[l] = i[l] as f32;
        }
        F8(out)
    }
    #[inline(always)]
    fn i_clamp(i: [i32; W], lo: i32, hi: i32) -> [i32; W] {
        i.map(|x| x.max(lo).min(hi))
    }
    #[inline(always)]
    fn i_mad(i: [i32; W], n: i32, j: [i32; W]) -> [i32; W] {
        let mut out = [0i32; W];
        for l in 0..W {
            out[l] = i[l] * n + j[l];
        }
        out
    }
    #[inline(always)]
    fn i_bit(i: [i32; W], m: i32) -> [bool; W] {
        i.map(|x| x & m != 0)
    }
    #[inline(always)]
    fn exp2i(k: [i32; W]) -> F8 {
        let mut out = [0.0f32; W];
        for l in 0..W {
            out[l] = f32::from_bits(((k[l] + 127) << 23) as u32);
        }
        F8(out)
    }
    #[inline(always)]
    fn i_add(i: [i32; W], c: i32) -> [i32; W] {
        i.map(|x| x.wrapping_add(c))
    }
    #[inline(always)]
    fn load(s: &[f32], i: usize) -> F8 {
        F8(s[i..i + W].try_into().expect("8 lanes"))
    }
    #[inline(always)]
    fn store(self, s: &mut [f32], i: usize) {
        s[i..i + W].copy_from_slice(&self.0);
    }
    #[inline(always)]
    fn load_strided(s: &[f32], i: usize, stride: usize, k: usize) -> F8 {
        let s = &s[stride * i..stride * (i + W)];
        let mut out = [0.0f32; W];
        for l in 0..W {
            out[l] = s[stride * l + k];
        }
        F8(out)
    }
    #[inline(always)]
    fn store_strided(self, s: &mut [f32], i: usize, stride: usize, k: usize) {
        let s = &mut s[stride * i..stride * (i + W)];
        for l in 0..W {
            s[stride * l + k] = self.0[l];
        }
    }
    #[inline(always)]
    fn load_u32(s: &[u32], i: usize) -> F8 {
        let s = &s[i..i + W];
        let mut out = [0.0f32; W];
        for l in 0..W {
            out[l] = s[l] as f32;
        }
        F8(out)
    }
    #[inline(always)]
    unsafe fn gather(d: &[f32], k: [i32; W], off: usize) -> F8 {
        let mut out = [0.0f32; W];
        for l in 0..W {
            debug_assert!((k[l] as usize + off) < d.len());
            // SAFETY: the caller guarantees every index is in range.
            out[l] = unsafe { *d.get_unchecked(k[l] as usize + off) };
        }
        F8(out)
    }
}
