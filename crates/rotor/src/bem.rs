//! The blade-element momentum solve of one element, in the propeller convention.
//!
//! Notation: V is the axial inflow (positive = climb, air arriving from the
//! front), U_r = omega r the blade speed, U_a = V + v_i the axial velocity through
//! the disk, U_t = U_r (1 - a') the tangential one, phi = atan2(U_a, U_t) the
//! inflow angle, alpha = beta - phi. Normal and tangential force coefficients:
//! Cn = cl cos phi - cd sin phi (thrust), Ct = cl sin phi + cd cos phi (torque).
//!
//! Momentum with the mass flux's magnitude (so every flow state is covered):
//! dT = 4 pi r rho |U_a| v_i F dr and dQ = 4 pi r^3 rho |U_a| a' omega F dr.
//! With k = sigma' Cn / (4 F sin^2 phi), k' = sigma' Ct / (4 F |sin phi| cos phi),
//! sigma' = B c / (2 pi r), equating with the blade element gives
//! v_i = k |U_a| and a'/(1 - a') = k'. Writing s = sign(phi) and
//! k_t = -s k (the loading in the turbine sense: positive when the rotor slows
//! the flow down), momentum theory gives U_a = V / (1 + k_t). The closure
//! (`axial_inv_g`) is a local thrust coefficient C(a_t), a_t = 1 - U_a / V:
//! - flow through the disk in the freestream's direction (a_t < 1): momentum
//!   for k_t <= 2/3 (a_t <= 0.4; every thrusting propeller state in climb and
//!   hover, and the windmill brake state), Buhl's empirical curve beyond (the
//!   turbulent-wake state, met by a thrusting propeller only in steep descent);
//! - flow against the freestream (a_t > 1: slow descent, the flow still going
//!   down through the disk): the empirical curve from a_t = 1 until it meets
//!   momentum theory at a_t = 1.672, momentum from there on towards hover.
//!   C(a_t) is thereby continuous over every state (momentum alone has a gap at
//!   a_t = 1).
//!
//! The residual (Ning 2014, "A simple solution method for the blade element
//! momentum equations with guaranteed convergence") in the inflow angle is
//! R(phi) = sin(phi) / G - (V / U_r) cos(phi) (1 + k'), G = U_a / V, bracketed
//! and solved with Brent's method. Special cases are exact, not limits:
//! - V = 0: v_i = k |U_a| with U_a = v_i gives R = s sin^2 phi - sigma' Cn / (4 F);
//! - omega = 0: the angular balance alone, R = 4 F |sin phi| cos phi + sigma' Ct;
//! - V = 0 and omega = 0: no load.

use crate::RotationalAugmentation;
use crate::airfoil::{Airfoil, LowReynolds};
use crate::limits::SPEED_OF_SOUND;

/// Flow state of an element at its solution.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum FlowState {
    /// No relative flow (V = 0, omega = 0).
    Still,
    /// Static (V = 0) or momentum-theory state (normal working, windmill brake,
    /// slow descent on the hover side of the empirical range).
    Momentum,
    /// Descent into the own wake, 0.4 < a_t < 1.672: Buhl's empirical curve.
    TurbulentWake,
}

/// Inputs of one element.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Section {
    pub r: f64,
    pub chord: f64,
    /// Twist, radians.
    pub beta: f64,
    pub sigma_p: f64,
}

#[derive(Clone, Copy, Debug)]
pub(crate) struct Rotor1 {
    pub blades: f64,
    pub r_tip: f64,
    pub r_hub: f64,
    pub tip_loss: bool,
    pub hub_loss: bool,
    pub mu: f64,
    pub augmentation: RotationalAugmentation,
    pub low_re: LowReynolds,
    pub mach: bool,
}

/// Angle below which the rotational augmentation acts fully; above it the
/// increment fades linearly to zero at 90 deg (CCBlade.jl's
/// `rotation_correction`, `alpha_max_corr = 30 deg`).
const AUG_FULL_DEG: f64 = 30.0;

/// Rotational augmentation (stall delay) of the 2-D coefficients at one element.
/// `a` is the angle of attack wrapped to [-pi, pi], (a0, m) the attached lift
/// line, `cd0` the drag at zero lift. The lift is moved towards the attached
/// line, cl += f max(0, m (a - a0) - cl): only where the polar lies below the
/// line (separating or stalled flow; in the attached range the increment is
/// the fit's small residual). f is clamped to [0, 1] (never past the
/// potential-flow line); the increments fade linearly from |alpha| = 30 deg to
/// zero at 90 deg.
/// - Snel et al. (1994): f = 3 (c/r)^2, drag unchanged;
/// - Du & Selig (1998), a = b = d = 1, m = 2 pi as in the paper:
///   Lambda = Omega R / sqrt(V^2 + (Omega R)^2), x = d / (Lambda r/R),
///   f_cl = [1.6 (c/r) / 0.1267 (a - (c/r)^x) / (b + (c/r)^x) - 1] / m,
///   f_cd likewise with x / 2, and cd -= f_cd (cd - cd0) weighted by the
///   separated share of the lift (so the attached range keeps its drag).
///
/// The line is m = 2 pi (thin-airfoil theory, as Du & Selig and Snel use it)
/// through the polar's zero-lift angle a0: low-Re XFOIL polars rise more
/// steeply than 2 pi over a laminar bubble, and a fitted slope would put the
/// line above the attainable lift.
#[allow(clippy::too_many_arguments)]
#[inline]
fn augment(
    rot: &Rotor1,
    sec: &Section,
    a: f64,
    (cl, cd): (f64, f64),
    (a0, m): (f64, f64),
    cd0: f64,
    v: f64,
    ur: f64,
) -> (f64, f64) {
    if m <= 0.0 || ur <= 0.0 {
        return (cl, cd);
    }
    let a_deg = a.to_degrees().abs();
    let fade = if a_deg <= AUG_FULL_DEG {
        1.0
    } else {
        ((90.0 - a_deg) / (90.0 - AUG_FULL_DEG)).clamp(0.0, 1.0)
    };
    // max(0, .) keeps the correction continuous in alpha (the residual must
    // not jump) and one-sided: lift only rises towards the attached line.
    let dcl = (m * (a - a0) - cl).max(0.0);
    let cr = sec.chord / sec.r;
    match rot.augmentation {
        RotationalAugmentation::None => (cl, cd),
        RotationalAugmentation::Snel => (cl + fade * (3.0 * cr * cr).min(1.0) * dcl, cd),
        RotationalAugmentation::DuSelig => {
            let omega_r = ur * rot.r_tip / sec.r;
            let lambda = omega_r / (v * v + omega_r * omega_r).sqrt();
            let x = 1.0 / (lambda * sec.r / rot.r_tip);
            let f = |x: f64| {
                let p = cr.powf(x);
                ((1.6 * cr / 0.1267 * (1.0 - p) / (1.0 + p) - 1.0) / m).clamp(0.0, 1.0)
            };
            let cl3 = cl + fade * f(x) * dcl;
            // The drag reduction in proportion to the separated share of the
            // lift, dcl / cl_linear (zero while attached, continuous).
            let sep = (dcl / (m * (a - a0)).max(1e-9)).clamp(0.0, 1.0);
            let cd3 = if cd > cd0 {
                cd - fade * sep * f(0.5 * x) * (cd - cd0)
            } else {
                cd
            };
            (cl3, cd3)
        }
    }
}

/// Solution of one element (per unit span, for all blades together, is left to
/// the caller: these are per blade).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct ElementSolution {
    pub phi: f64,
    pub alpha: f64,
    pub w: f64,
    pub re: f64,
    pub cl: f64,
    pub cd: f64,
    pub f: f64,
    /// Normal (thrust) force per unit span per blade, N/m.
    pub np: f64,
    /// Tangential force per unit span per blade, N/m.
    pub tp: f64,
    /// Induced axial velocity v_i (positive along the slipstream), m/s.
    pub v_induced: f64,
    /// Induced tangential (swirl) velocity at the disk, m/s.
    pub v_swirl: f64,
    pub state: Option<FlowState>,
}

struct Eval {
    r: f64,
    valid: bool,
    sol: ElementSolution,
}

#[inline]
fn prandtl(rot: &Rotor1, r: f64, sphi_abs: f64) -> f64 {
    let s = sphi_abs.max(1e-12);
    let mut f = 1.0;
    if rot.tip_loss {
        let x = rot.blades / 2.0 * (rot.r_tip - r) / (r * s);
        f *= std::f64::consts::FRAC_2_PI * (-x).exp().clamp(0.0, 1.0).acos();
    }
    if rot.hub_loss && rot.r_hub > 0.0 {
        let x = rot.blades / 2.0 * (r - rot.r_hub) / (rot.r_hub * s);
        f *= std::f64::consts::FRAC_2_PI * (-x).exp().clamp(0.0, 1.0).acos();
    }
    f.max(1e-6)
}

/// Buhl's (2005) empirical axial induction for the turbulent-wake state, in the
/// turbine sense (a_t in (0.4, 1)), given k_t > 2/3 and the loss factor F.
#[inline]
fn buhl(k_t: f64, f: f64) -> f64 {
    let g1 = 2.0 * f * k_t - (10.0 / 9.0 - f);
    let g2 = (2.0 * f * k_t - f * (4.0 / 3.0 - f)).max(0.0);
    let g3 = 2.0 * f * k_t - (25.0 / 9.0 - 2.0 * f);
    if g3.abs() < 1e-6 {
        1.0 - 1.0 / (2.0 * g2.sqrt())
    } else {
        (g1 - g2.sqrt()) / g3
    }
}

#[inline]
fn residual(phi: f64, sec: &Section, rot: &Rotor1, af: &Airfoil, v: f64, ur: f64, rho: f64) -> Eval {
    let (sphi, cphi) = phi.sin_cos();
    let s = if phi >= 0.0 { 1.0 } else { -1.0 };
    let alpha = sec.beta - phi;
    let w0 = (v * v + ur * ur).sqrt();
    let re = rho * w0 * sec.chord / rot.mu;
    let (mut cl, mut cd, a0, _) = af.eval_with(alpha, re, rot.low_re);
    let m = std::f64::consts::TAU;
    if rot.augmentation != RotationalAugmentation::None {
        let a = (alpha + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        let cd0 = af.eval_with(a0, re, rot.low_re).1;
        (cl, cd) = augment(rot, sec, a, (cl, cd), (a0, m), cd0, v, ur);
    }
    if rot.mach {
        // Prandtl-Glauert on the section lift, M = W / a (capped at 0.9).
        let mach = (w0 / SPEED_OF_SOUND).min(0.9);
        cl /= (1.0 - mach * mach).sqrt();
    }
    let cn = cl * cphi - cd * sphi;
    let ct = cl * sphi + cd * cphi;
    let f = prandtl(rot, sec.r, sphi.abs());
    let mut sol = ElementSolution {
        phi,
        alpha,
        re,
        cl,
        cd,
        f,
        ..Default::default()
    };
    if ur == 0.0 {
        // omega = 0: angular balance only; U_a from the axial relation.
        let r = 4.0 * f * sphi.abs() * cphi + sec.sigma_p * ct;
        let k = sec.sigma_p * cn / (4.0 * f * sphi * sphi);
        let (inv_g, state, ok) = axial_inv_g(-s * k, s * v > 0.0);
        let ua = v / inv_g;
        let w = (ua / sphi).abs();
        sol.w = w;
        sol.v_induced = ua - v;
        sol.v_swirl = -w * cphi;
        sol.state = Some(state);
        let valid = ok && ua * s > 0.0 && w.is_finite();
        return finish(r, valid, sol, sec, rho);
    }
    let kp = sec.sigma_p * ct / (4.0 * f * sphi.abs() * cphi);
    let ut = ur / (1.0 + kp);
    let w = ut / cphi;
    sol.w = w;
    sol.v_swirl = ur - ut;
    let valid_t = w > 0.0 && w.is_finite();
    if v == 0.0 {
        let r = s * sphi * sphi - sec.sigma_p * cn / (4.0 * f);
        sol.v_induced = ut * sphi / cphi;
        sol.state = Some(FlowState::Momentum);
        return finish(r, valid_t, sol, sec, rho);
    }
    let k = sec.sigma_p * cn / (4.0 * f * sphi * sphi);
    let (inv_g, state, ok) = axial_inv_g(-s * k, s * v > 0.0);
    let r = sphi * inv_g - (v / ur) * cphi * (1.0 + kp);
    let ua = v / inv_g;
    sol.v_induced = ua - v;
    sol.state = Some(state);
    let valid = ok && valid_t && ua * s > 0.0 && ua.is_finite();
    finish(r, valid, sol, sec, rho)
}

/// Where C1 meets momentum theory 4 a (a - 1) against the stream:
/// 22 a^2 - 32 a - 8 = 0, with C1(a) = 8/9 - 4/9 a + 14/9 a^2 (Buhl's curve at F = 1).
const A_CROSS: f64 = 1.672_027_713_219_387_7;

/// Axial closure. `k_t` is the element loading in the turbine sense (positive
/// when the rotor slows the oncoming flow), `with_stream` whether the flow
/// crosses the disk in the freestream's direction. Returns 1/G = V / U_a, the
/// flow state, and whether the closure has a solution at this loading.
///
/// The local thrust coefficient C = dT / (q_inf dA) is F times a curve C1(a_t)
/// (F multiplies the empirical curve as it multiplies momentum theory, so
/// a_t(k_t) does not depend on F):
/// - with the stream (a_t < 1): momentum 4 a (1 - a) for a_t <= 0.4, the
///   empirical curve beyond (turbulent-wake state);
/// - against the stream (a_t > 1: the flow through the disk opposes a descent,
///   the vortex-ring region next to hover): the empirical curve from
///   C1(1) = 2 until it meets momentum theory 4 a (a - 1) at a_t = 1.672,
///   momentum beyond (on towards hover, a_t -> infinity).
///
/// Momentum alone would jump from C = 2 to C = 0 at a_t = 1, so thrust would
/// jump where an element passes from one state to the next as the descent
/// rate changes; with this closure C(a_t) is continuous and increasing over
/// every state.
#[inline]
fn axial_inv_g(k_t: f64, with_stream: bool) -> (f64, FlowState, bool) {
    if with_stream {
        if k_t > 2.0 / 3.0 {
            return (1.0 / (1.0 - buhl(k_t, 1.0)), FlowState::TurbulentWake, true);
        }
        return (1.0 + k_t, FlowState::Momentum, 1.0 + k_t > 0.0);
    }
    // Against the stream: K = -k_t satisfies 4 K (a - 1)^2 = C1(a), a > 1.
    let kk = -k_t;
    // K runs from infinity (a_t -> 1+) down to 1 (hover, a_t -> infinity).
    let k_cross = A_CROSS / (A_CROSS - 1.0);
    if kk > 1.0 && kk <= k_cross {
        let a_m = kk / (kk - 1.0);
        return (1.0 / (1.0 - a_m), FlowState::Momentum, true);
    }
    if kk > k_cross {
        // (4K - 14/9) a^2 - (8K - 4/9) a + (4K - 8/9) = 0, root in (1, A_CROSS].
        let qa = 4.0 * kk - 14.0 / 9.0;
        let qb = -(8.0 * kk - 4.0 / 9.0);
        let qc = 4.0 * kk - 8.0 / 9.0;
        let sq = (qb * qb - 4.0 * qa * qc).max(0.0).sqrt();
        for a_b in [(-qb - sq) / (2.0 * qa), (-qb + sq) / (2.0 * qa)] {
            if a_b > 1.0 && a_b <= A_CROSS + 1e-9 {
                return (1.0 / (1.0 - a_b), FlowState::TurbulentWake, true);
            }
        }
    }
    (1.0 + k_t, FlowState::Momentum, false)
}

#[inline]
fn finish(r: f64, valid: bool, mut sol: ElementSolution, sec: &Section, rho: f64) -> Eval {
    let q = 0.5 * rho * sol.w * sol.w * sec.chord;
    let (sphi, cphi) = sol.phi.sin_cos();
    sol.np = (sol.cl * cphi - sol.cd * sphi) * q;
    sol.tp = (sol.cl * sphi + sol.cd * cphi) * q;
    Eval {
        r,
        valid: valid && r.is_finite(),
        sol,
    }
}

/// Brent's method on [a, b] with f(a), f(b) of opposite sign.
fn brent(mut fx: impl FnMut(f64) -> f64, mut a: f64, mut b: f64, mut fa: f64, mut fb: f64) -> f64 {
    const TOL: f64 = 1e-12;
    if fa.abs() < fb.abs() {
        std::mem::swap(&mut a, &mut b);
        std::mem::swap(&mut fa, &mut fb);
    }
    let mut c = a;
    let mut fc = fa;
    let mut d = b - a;
    let mut mflag = true;
    for _ in 0..100 {
        if fb == 0.0 || (b - a).abs() < TOL {
            return b;
        }
        let mut s = if fa != fc && fb != fc {
            a * fb * fc / ((fa - fb) * (fa - fc))
                + b * fa * fc / ((fb - fa) * (fb - fc))
                + c * fa * fb / ((fc - fa) * (fc - fb))
        } else {
            b - fb * (b - a) / (fb - fa)
        };
        let lo = (3.0 * a + b) / 4.0;
        let cond1 = !((s > lo.min(b)) && (s < lo.max(b)));
        let cond2 = mflag && (s - b).abs() >= (b - c).abs() / 2.0;
        let cond3 = !mflag && (s - b).abs() >= (c - d).abs() / 2.0;
        let cond4 = mflag && (b - c).abs() < TOL;
        let cond5 = !mflag && (c - d).abs() < TOL;
        if cond1 || cond2 || cond3 || cond4 || cond5 {
            s = 0.5 * (a + b);
            mflag = true;
        } else {
            mflag = false;
        }
        let fs = fx(s);
        d = c;
        c = b;
        fc = fb;
        if fa * fs < 0.0 {
            b = s;
            fb = fs;
        } else {
            a = s;
            fa = fs;
        }
        if fa.abs() < fb.abs() {
            std::mem::swap(&mut a, &mut b);
            std::mem::swap(&mut fa, &mut fb);
        }
    }
    b
}

/// Number of uniform samples per quadrant when searching a bracket.
const NPTS: usize = 24;
/// Halvings of the last interval when a quadrant ends at phi = 0.
const NREFINE: usize = 20;

/// Sample angles from `start` (excluded) to `end` (included): uniform, and
/// when `end` is next to phi = 0 the last uniform interval is refined
/// geometrically towards it, so a physical root close to zero inflow angle is
/// not lost between two samples next to the degenerate root at phi -> 0.
fn samples(start: f64, end: f64) -> impl Iterator<Item = f64> {
    let step = (end - start) / NPTS as f64;
    let near_zero = end.abs() < 1e-3;
    let uniform_last = if near_zero { NPTS - 1 } else { NPTS };
    let last = start + step * uniform_last as f64;
    let uniform = (1..=uniform_last).map(move |i| start + step * i as f64);
    let refine = (1..=NREFINE)
        .filter(move |_| near_zero)
        .map(move |k| end + (last - end) * 0.5f64.powi(k as i32));
    uniform.chain(refine).chain(near_zero.then_some(end))
}
const EPS: f64 = 1e-7;

/// Solves one element. `None` when no valid root exists in any quadrant.
pub(crate) fn solve_element(
    sec: &Section,
    rot: &Rotor1,
    af: &Airfoil,
    v: f64,
    omega: f64,
    rho: f64,
) -> Option<ElementSolution> {
    use std::f64::consts::{FRAC_PI_2, PI};
    let ur = omega * sec.r;
    if v == 0.0 && ur == 0.0 {
        return Some(ElementSolution {
            state: Some(FlowState::Still),
            ..Default::default()
        });
    }
    // Quadrants in search order, each scanned from its outer edge (+-90 deg, or
    // +-180 deg) towards phi = 0. Near phi = 0 the swirl equation has a
    // degenerate root (a' -> 1, the swirl cancelling the blade speed, which
    // BEM admits when the flow through the disk stalls); scanning from outside
    // finds the physical root first.
    let q1 = (FRAC_PI_2 - EPS, EPS);
    let q2 = (-FRAC_PI_2 + EPS, -EPS);
    let q3 = (PI - EPS, FRAC_PI_2 + EPS);
    let q4 = (-PI + EPS, -FRAC_PI_2 - EPS);
    let order: [(f64, f64); 4] = if ur == 0.0 {
        // Stationary blade: the flow goes the freestream's way, phi near +-90 deg.
        if v > 0.0 {
            [(FRAC_PI_2, EPS), (FRAC_PI_2, PI - EPS), q2, q4]
        } else {
            [(-FRAC_PI_2, -EPS), (-FRAC_PI_2, -PI + EPS), q1, q3]
        }
    } else if v == 0.0 && sec.beta < 0.0 {
        [q2, q1, q4, q3]
    } else {
        // Climb, hover, and descent (flow through the disk in hover's direction
        // first; with the continuous closure the physical root is unique).
        [q1, q2, q3, q4]
    };
    let eval = |phi: f64| residual(phi, sec, rot, af, v, ur, rho);
    for (start, end) in order {
        let mut prev_phi = start;
        let mut prev = eval(start);
        for phi in samples(start, end) {
            let cur = eval(phi);
            if changes_sign(prev.r, cur.r) {
                // Several roots can share one scan interval (a polar's stall
                // wiggles): subdivide it from the outer side so the root
                // taken is the outermost, as the scan order intends.
                let mut a = (prev_phi, prev.r);
                for m in 1..=SUBDIV {
                    let x = if m == SUBDIV {
                        phi
                    } else {
                        prev_phi + (phi - prev_phi) * m as f64 / SUBDIV as f64
                    };
                    let fx = if m == SUBDIV { cur.r } else { eval(x).r };
                    if changes_sign(a.1, fx)
                        && let Some(sol) = accept(&eval, a, (x, fx))
                    {
                        return Some(sol);
                    }
                    a = (x, fx);
                }
            }
            prev_phi = phi;
            prev = cur;
        }
    }
    None
}

/// Sub-intervals a bracketing scan interval is split into before Brent.
const SUBDIV: usize = 8;

#[inline]
fn changes_sign(a: f64, b: f64) -> bool {
    a.is_finite() && b.is_finite() && a * b <= 0.0
}

/// Brent's root on a bracketing interval, accepted only if it is a real root
/// of a valid state (a sign change across a jump of the closure is not).
fn accept(
    eval: &impl Fn(f64) -> Eval,
    (x0, f0): (f64, f64),
    (x1, f1): (f64, f64),
) -> Option<ElementSolution> {
    let root = if f0 == 0.0 {
        x0
    } else if f1 == 0.0 {
        x1
    } else {
        brent(|x| eval(x).r, x0, x1, f0, f1)
    };
    let e = eval(root);
    (e.valid && e.r.abs() < 1e-7).then_some(e.sol)
}

/// Every valid root in (0, 90 deg) found by a uniform scan of `n` points and
/// Brent in each sign change, outermost (largest phi) first. Test support.
#[cfg(test)]
pub(crate) fn all_roots_q1(
    sec: &Section,
    rot: &Rotor1,
    af: &Airfoil,
    v: f64,
    omega: f64,
    rho: f64,
    n: usize,
) -> Vec<f64> {
    let ur = omega * sec.r;
    let eval = |phi: f64| residual(phi, sec, rot, af, v, ur, rho);
    let top = std::f64::consts::FRAC_PI_2 - EPS;
    let mut roots = Vec::new();
    let mut prev = (top, eval(top).r);
    for k in 1..=n {
        let x = top - (top - EPS) * k as f64 / n as f64;
        let cur = (x, eval(x).r);
        if changes_sign(prev.1, cur.1)
            && let Some(sol) = accept(&eval, prev, cur)
        {
            roots.push(sol.phi);
        }
        prev = cur;
    }
    roots
}
