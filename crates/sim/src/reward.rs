//! Reward terms of the paper's eqs. 14-24, one function each (f32, as the simulator uses them).
//! `d` is always the unit direction to the current target (eq. 33), `v` the world velocity.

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
    alpha * (d_prev - d_curr)
}

#[inline(always)]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline(always)]
fn norm(a: [f32; 3]) -> f32 {
    dot(a, a).sqrt()
}

/// Eq. 17: `0.5 (v . d) / (|v| |d|)`; 0 when the drone is at rest.
#[inline(always)]
pub fn r_smoothness(v: [f32; 3], d: [f32; 3]) -> f32 {
    0.5 * dot(v, d) / (norm(v) * norm(d) + EPS)
}

/// Eq. 18: `0.3 exp(-0.5 ((|v| - v_opt) / 1.0)^2)`.
#[inline(always)]
pub fn r_speed(speed: f32, v_opt: f32) -> f32 {
    let x = speed - v_opt;
    0.3 * crate::fastmath::exp(-0.5 * x * x)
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
    0.2 * crate::fastmath::exp(-2.0 * (h - h_target).abs())
}

/// Eq. 23: `0.3 (v . d) / |v|` (0 at rest).
#[inline(always)]
pub fn r_alignment(v: [f32; 3], d: [f32; 3]) -> f32 {
    0.3 * dot(v, d) / (norm(v) + EPS)
}
