//! Reward terms of the paper's eqs. 14-24, one function each. The public functions are the f32
//! forms (what the tests check by hand); the batched step runs the same sources over 8 lanes.
//! `d` is always the unit direction to the current target (eq. 33), `v` the world velocity.

use crate::fastmath;
use crate::lanes::Real;

/// Small constant of eq. 33 and the cosine denominators.
pub const EPS: f32 = 1e-8;

/// Eq. 15: penalty per step.
#[inline(always)]
pub fn r_time() -> f32 {
    -0.05
}

/// Eq. 16: `alpha (d_prev - d_curr)`, distances to the target current at the start of the step.
#[inline(always)]
pub fn r_progress(alpha: f32, d_prev: f32, d_curr: f32) -> f32 {
    progress(alpha, d_prev, d_curr)
}

/// Eq. 17: `0.5 (v . d) / (|v| |d|)`; 0 when the drone is at rest.
#[inline(always)]
pub fn r_smoothness(v: [f32; 3], d: [f32; 3]) -> f32 {
    smoothness(v, d)
}

/// Eq. 18: `0.3 exp(-0.5 ((|v| - v_opt) / 1.0)^2)`.
#[inline(always)]
pub fn r_speed(speed: f32, v_opt: f32) -> f32 {
    speed_term(speed, v_opt)
}

/// Time bonus factor `t_f = clip(1 - t / T_max, 0.5, 1)`, t and T_max in steps.
#[inline(always)]
pub fn time_factor(t: f32, t_max: f32) -> f32 {
    (1.0 - t / t_max).clamp(0.5, 1.0)
}

/// Eq. 24: `w_r = 5 w_base + b_final` for the final waypoint, `w_base` otherwise.
#[inline(always)]
pub fn waypoint_weight(w_base: f32, b_final: f32, is_final: bool) -> f32 {
    if is_final { 5.0 * w_base + b_final } else { w_base }
}

/// Eq. 19 when a waypoint is reached: `w_r t_f`.
#[inline(always)]
pub fn r_waypoint(w_r: f32, t_f: f32) -> f32 {
    w_r * t_f
}

/// Eq. 20 when all waypoints are reached: `(T_max - t) 0.2`, in steps.
#[inline(always)]
pub fn r_completion(t: f32, t_max: f32) -> f32 {
    (t_max - t) * 0.2
}

/// Eq. 22: `0.2 exp(-2 |h - h_target|)`.
#[inline(always)]
pub fn r_height(h: f32, h_target: f32) -> f32 {
    height(h, h_target)
}

/// Eq. 23: `0.3 (v . d) / |v|` (0 at rest).
#[inline(always)]
pub fn r_alignment(v: [f32; 3], d: [f32; 3]) -> f32 {
    alignment(v, d)
}

#[inline(always)]
pub(crate) fn dot<R: Real>(a: [R; 3], b: [R; 3]) -> R {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline(always)]
pub(crate) fn progress<R: Real>(alpha: R, d_prev: R, d_curr: R) -> R {
    alpha * (d_prev - d_curr)
}

#[inline(always)]
pub(crate) fn smoothness<R: Real>(v: [R; 3], d: [R; 3]) -> R {
    R::splat(0.5) * dot(v, d) / (dot(v, v).sqrt() * dot(d, d).sqrt() + R::splat(EPS))
}

#[inline(always)]
pub(crate) fn speed_term<R: Real>(speed: R, v_opt: f32) -> R {
    let x = speed - R::splat(v_opt);
    R::splat(0.3) * fastmath::exp(R::splat(-0.5) * x * x)
}

#[inline(always)]
pub(crate) fn height<R: Real>(h: R, h_target: f32) -> R {
    let d = h - R::splat(h_target);
    let ad = R::select(d.lt(R::splat(0.0)), -d, d);
    R::splat(0.2) * fastmath::exp(R::splat(-2.0) * ad)
}

#[inline(always)]
pub(crate) fn alignment<R: Real>(v: [R; 3], d: [R; 3]) -> R {
    R::splat(0.3) * dot(v, d) / (dot(v, v).sqrt() + R::splat(EPS))
}

/// The per-step part of eq. 14 (eqs. 15-18 and, with `special` = 1, 21-23) from the previous
/// position, the new position and velocity, and the target. Returns (reward, d_curr, |v|).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn step_reward<R: Real>(
    p0: [R; 3],
    p: [R; 3],
    v: [R; 3],
    target: [R; 3],
    alpha: R,
    special: R,
    v_opt: f32,
    h_target: f32,
) -> (R, R, R) {
    let sub = |a: [R; 3], b: [R; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let d0 = sub(target, p0);
    let d_prev = dot(d0, d0).sqrt();
    let dvec = sub(target, p);
    let d_curr = dot(dvec, dvec).sqrt();
    let inv = R::splat(1.0) / (d_curr + R::splat(EPS));
    let dir = [dvec[0] * inv, dvec[1] * inv, dvec[2] * inv];
    let speed = dot(v, v).sqrt();
    let sp_terms = height(p[2], h_target) + alignment(v, dir);
    let r = R::splat(r_time())
        + progress(alpha, d_prev, d_curr)
        + smoothness(v, dir)
        + speed_term(speed, v_opt)
        + special * sp_terms;
    (r, d_curr, speed)
}
