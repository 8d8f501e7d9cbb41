//! One step of a chunk: physics (8 lanes at a time), reward terms and flags, observations,
//! then the rare events (targets, bonuses, ends, summaries, resets) lane by lane.

use super::state::{Chunk, PhysSlices};
use super::task_rt::gate_passed;
use super::task_rt::segment_distance_sq;
use super::{CHUNK, Ctx, EpisodeSummary, FlightStats};
use crate::dynamics::{Consts, Params, Trig, clip, ideal_forces, integrate, motor_step, rotor_forces};
use crate::lanes::{F8, Real, W};
use crate::reward;
use crate::task::TaskKind;
use crate::{ACT_DIM, OBS_DIM};

/// Per-step intermediate values of one chunk (on the stack, so they never travel to memory).
struct Scratch {
    /// Position before the step.
    ox: [f32; CHUNK],
    oy: [f32; CHUNK],
    oz: [f32; CHUNK],
    /// Per-step reward terms (before bonuses and penalties).
    rew: [f32; CHUNK],
    /// Distance to the target after the step.
    dcur: [f32; CHUNK],
    /// Speed after the step.
    spd: [f32; CHUNK],
    /// cos(phi) cos(theta) after the step.
    tilt: [f32; CHUNK],
    /// Electrical power into the ESCs over the step, W (0 without an electrical drive).
    pwr: [f32; CHUNK],
    flags: [u8; CHUNK],
}

impl Scratch {
    fn new() -> Scratch {
        Scratch {
            ox: [0.0; CHUNK],
            oy: [0.0; CHUNK],
            oz: [0.0; CHUNK],
            rew: [0.0; CHUNK],
            dcur: [0.0; CHUNK],
            spd: [0.0; CHUNK],
            tilt: [0.0; CHUNK],
            pwr: [0.0; CHUNK],
            flags: [0; CHUNK],
        }
    }
}

/// Flag bits written by the vectorised reward pass.
const F_REACHED: u8 = 1;
const F_CRASH: u8 = 2;
const F_HOLD: u8 = 4;
const F_TIMEOUT: u8 = 8;

impl Chunk {
    /// Dynamics and attitude trig of every lane: groups of 8 lanes through the wide kernel,
    /// the remainder through the scalar one (same operations, same bits).
    #[inline(always)]
    fn physics<const BEM: bool>(&mut self, ctx: &Ctx<'_>, actions: &[f32], scr: &mut Scratch) {
        let n = self.len;
        let mut sl = self.phys_slices(&mut scr.tilt, &mut scr.ox, &mut scr.oy, &mut scr.oz, &mut scr.pwr);
        let act = &actions[..n * ACT_DIM];
        let np = (!ctx.dr_on).then_some(&ctx.nominal_params);
        let mut i = 0;
        while i + W <= n {
            sl.lane::<F8, BEM>(i, ctx.c, act, ctx.dt, np);
            i += W;
        }
        while i < n {
            sl.lane::<f32, BEM>(i, ctx.c, act, ctx.dt, np);
            i += 1;
        }
    }

    /// The per-step reward terms (eqs. 14-18, 21-23) of every lane, 8 lanes at a time, and the
    /// reach / hold / crash / timeout flags; the rare events are handled afterwards lane by lane.
    #[inline(always)]
    fn rewards(&mut self, ctx: &Ctx<'_>, scr: &mut Scratch) {
        let n = self.len;
        let task = ctx.task;
        let Chunk {
            px,
            py,
            pz,
            vx,
            vy,
            vz,
            wp,
            wq,
            wr,
            l_alpha,
            l_thr,
            l_special,
            tgx,
            tgy,
            tgz,
            t,
            ..
        } = self;
        let Scratch {
            ox,
            oy,
            oz,
            rew,
            dcur,
            spd,
            tilt,
            flags,
            ..
        } = scr;
        let (ox, oy, oz): (&[f32], &[f32], &[f32]) = (ox, oy, oz);
        #[inline(always)]
        #[allow(clippy::too_many_arguments)]
        fn lanes<R: Real>(
            i: usize,
            s: [&[f32]; 17],
            rew: &mut [f32],
            dcur: &mut [f32],
            spd: &mut [f32],
            v_opt: f32,
            h_target: f32,
        ) {
            let ld = |k: usize| R::load(s[k], i);
            let (r, d, v) = reward::step_reward(
                [ld(0), ld(1), ld(2)],
                [ld(3), ld(4), ld(5)],
                [ld(6), ld(7), ld(8)],
                [ld(9), ld(10), ld(11)],
                ld(12),
                ld(13),
                v_opt,
                h_target,
            );
            r.store(rew, i);
            d.store(dcur, i);
            v.store(spd, i);
        }
        let src: [&[f32]; 17] = [
            ox, oy, oz, px, py, pz, vx, vy, vz, tgx, tgy, tgz, l_alpha, l_special, wp, wq, wr,
        ];
        let mut i = 0;
        while i + W <= n {
            lanes::<F8>(i, src, rew, dcur, spd, task.v_opt, task.h_target);
            i += W;
        }
        while i < n {
            lanes::<f32>(i, src, rew, dcur, spd, task.v_opt, task.h_target);
            i += 1;
        }
        let (bmin, bmax) = (task.bmin, task.bmax);
        for i in 0..n {
            let (x, y, z) = (px[i], py[i], pz[i]);
            let ti = t[i] + 1;
            t[i] = ti;
            let inside =
                x > bmin[0] && x < bmax[0] && y > bmin[1] && y < bmax[1] && z > bmin[2] && z < bmax[2];
            let w2 = wp[i] * wp[i] + wq[i] * wq[i] + wr[i] * wr[i];
            // NaN anywhere fails `inside` or the rate / tilt / speed comparisons: a crash
            let sane =
                inside && w2 <= task.max_rate2 && tilt[i] >= task.cos_tilt_max && spd[i] < f32::INFINITY;
            let (d_curr, speed) = (dcur[i], spd[i]);
            let reached = d_curr < l_thr[i];
            let hold = d_curr < task.hold_r && speed < task.hold_v;
            flags[i] = ((reached as u8) * F_REACHED)
                | ((!sane as u8) * F_CRASH)
                | ((hold as u8) * F_HOLD)
                | (((ti >= task.t_max) as u8) * F_TIMEOUT);
        }
    }

    /// Waypoint and gate progress, bonuses, success, termination, summaries and resets.
    #[allow(clippy::too_many_arguments)]
    fn events(
        &mut self,
        ctx: &Ctx<'_>,
        scr: &Scratch,
        obs: &mut [f32],
        rew: &mut [f32],
        term: &mut [bool],
        trunc: &mut [bool],
    ) {
        let task = ctx.task;
        for i in 0..self.len {
            let f = scr.flags[i];
            let mut r = scr.rew[i];
            let t = self.t[i];
            let lvl = &task.levels[self.level[i] as usize];
            let wpi = self.wpi[i] as usize;
            let reached = match task.kind {
                TaskKind::Hover => {
                    if f & F_HOLD != 0 {
                        self.hold[i] += 1;
                        r += lvl.w_base / task.hold_steps as f32;
                    } else {
                        self.hold[i] = 0;
                    }
                    false
                }
                TaskKind::Waypoints | TaskKind::Reach => f & F_REACHED != 0,
                TaskKind::Gates => gate_passed(
                    &lvl.gates[wpi],
                    [scr.ox[i], scr.oy[i], scr.oz[i]],
                    [self.px[i], self.py[i], self.pz[i]],
                ),
            };
            self.accumulate_flight(i, ctx, scr);
            let mut success = false;
            // the observation pass wrote this lane before its target changed or it was reset
            let mut dirty = false;
            if reached {
                let n = if task.kind == TaskKind::Reach {
                    1
                } else {
                    lvl.targets.len()
                };
                let is_final = wpi + 1 >= n;
                let (tf, tmax) = (t as f32, task.t_max as f32);
                let w_r = reward::waypoint_weight(lvl.w_base, task.b_final, is_final);
                r += reward::r_waypoint(w_r, reward::time_factor(tf, tmax));
                if is_final {
                    r += reward::r_completion(tf, tmax);
                    success = true;
                } else {
                    self.wpi[i] = (wpi + 1) as u32;
                    // the next leg of the reference path starts at the target just reached
                    [self.lgx[i], self.lgy[i], self.lgz[i]] = [self.tgx[i], self.tgy[i], self.tgz[i]];
                    [self.tgx[i], self.tgy[i], self.tgz[i]] = lvl.targets[wpi + 1];
                    dirty = true;
                }
            }
            let crashed = f & F_CRASH != 0;
            if crashed {
                r -= task.crash_penalty;
                success = false;
            }
            let terminated = crashed || success;
            let truncated = !terminated && f & F_TIMEOUT != 0;
            if truncated && task.kind == TaskKind::Hover {
                success = self.hold[i] >= task.hold_steps;
            }
            self.ret[i] += r;
            rew[i] = r;
            term[i] = terminated;
            trunc[i] = truncated;
            if terminated || truncated {
                let mut final_obs = [0.0; OBS_DIM];
                self.write_obs(i, &mut final_obs);
                self.finished.push(EpisodeSummary {
                    env: self.base + i,
                    episode_return: self.ret[i],
                    length: t,
                    success,
                    level: self.level[i] as usize,
                    crashed,
                    final_obs,
                    flight: self.flight_stats(i, ctx, success),
                });
                self.reset_lane(i, ctx);
                dirty = true;
            }
            if dirty {
                self.write_obs(i, &mut obs[i * OBS_DIM..(i + 1) * OBS_DIM]);
            }
        }
    }

    /// Adds this step to lane `i`'s flight metrics: the pack energy over the step, the squared
    /// distance to the reference path after it and the lowest cos(tilt) so far.
    #[inline(always)]
    fn accumulate_flight(&mut self, i: usize, ctx: &Ctx<'_>, scr: &Scratch) {
        if let Some(el) = ctx.energy {
            self.energy_j[i] += el.pack_power_w(f64::from(scr.pwr[i])) * ctx.dt64;
        }
        let p = [self.px[i], self.py[i], self.pz[i]];
        let a = [self.lgx[i], self.lgy[i], self.lgz[i]];
        let b = [self.tgx[i], self.tgy[i], self.tgz[i]];
        self.d2_sum[i] += f64::from(segment_distance_sq(p, a, b));
        self.cmin[i] = self.cmin[i].min(scr.tilt[i]);
    }

    /// Lane `i`'s flight metrics at the end of its episode (`success` as judged this step).
    fn flight_stats(&self, i: usize, ctx: &Ctx<'_>, success: bool) -> FlightStats {
        let task = ctx.task;
        let steps = self.t[i].max(1);
        let total = if task.kind == TaskKind::Reach {
            1
        } else {
            task.levels[self.level[i] as usize].targets.len() as u32
        };
        let passed = match task.kind {
            TaskKind::Hover => u32::from(success),
            _ if success => total,
            _ => self.wpi[i],
        };
        FlightStats {
            task: task.kind,
            duration_s: f64::from(steps) * ctx.dt64,
            energy_j: ctx.energy.map(|_| self.energy_j[i]),
            position_rmse_m: (self.d2_sum[i] / f64::from(steps)).sqrt(),
            // NaN (a diverged state) counts as the worst tilt
            max_tilt_deg: if self.cmin[i].is_nan() {
                180.0
            } else {
                f64::from(self.cmin[i].clamp(-1.0, 1.0)).acos().to_degrees()
            },
            targets_passed: passed,
            targets_total: total,
            lap_time_s: (task.kind != TaskKind::Hover).then(|| {
                let steps = if success { self.t[i] } else { task.t_max };
                f64::from(steps) * ctx.dt64
            }),
        }
    }

    #[inline(always)]
    fn step_impl<const BEM: bool>(
        &mut self,
        ctx: &Ctx<'_>,
        actions: &[f32],
        obs: &mut [f32],
        rew: &mut [f32],
        term: &mut [bool],
        trunc: &mut [bool],
    ) {
        self.finished.clear();
        let mut scr = Scratch::new();
        self.physics::<BEM>(ctx, actions, &mut scr);
        self.rewards(ctx, &mut scr);
        self.observe_lanes(obs);
        self.events(ctx, &scr, obs, rew, term, trunc);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn step_avx2<const BEM: bool>(
        &mut self,
        ctx: &Ctx<'_>,
        actions: &[f32],
        obs: &mut [f32],
        rew: &mut [f32],
        term: &mut [bool],
        trunc: &mut [bool],
    ) {
        self.step_impl::<BEM>(ctx, actions, obs, rew, term, trunc)
    }

    /// One step of every lane. Uses AVX2 code when the CPU has it: the same IEEE operations
    /// in the same order, so the results are the same bits either way.
    pub(super) fn step<const BEM: bool>(
        &mut self,
        ctx: &Ctx<'_>,
        actions: &[f32],
        obs: &mut [f32],
        rew: &mut [f32],
        term: &mut [bool],
        trunc: &mut [bool],
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 support was just detected at run time.
            unsafe { self.step_avx2::<BEM>(ctx, actions, obs, rew, term, trunc) };
            return;
        }
        self.step_impl::<BEM>(ctx, actions, obs, rew, term, trunc)
    }
}

impl PhysSlices<'_> {
    /// Steps the lane(s) starting at `i` (one lane for `f32`, eight for `F8`).
    #[inline(always)]
    fn lane<R: Real, const BEM: bool>(
        &mut self,
        i: usize,
        c: &Consts,
        act: &[f32],
        dt: f32,
        np: Option<&Params>,
    ) {
        let ld = |s: &[f32]| R::load(s, i);
        let a = clip([
            R::load_strided(act, i, ACT_DIM, 0),
            R::load_strided(act, i, ACT_DIM, 1),
            R::load_strided(act, i, ACT_DIM, 2),
            R::load_strided(act, i, ACT_DIM, 3),
        ]);
        // per-env parameters, or the nominal ones (the same values) when nothing is randomised
        let prm = |s: &[f32], nominal: fn(&Params) -> f32| match np {
            Some(p) => R::splat(nominal(p)),
            None => R::load(s, i),
        };
        let mut e = [ld(self.phi), ld(self.theta), ld(self.psi)];
        let t = Trig::of(e);
        let mut vel = [ld(self.vx), ld(self.vy), ld(self.vz)];
        let mut w = [ld(self.wp), ld(self.wq), ld(self.wr)];
        let tscale = prm(self.tscale, |p| p.thrust_scale);
        let (acc, tau) = if BEM {
            let mut m = [ld(self.m0), ld(self.m1), ld(self.m2), ld(self.m3)];
            motor_step(a, &mut m, c, prm(self.alpha, |p| p.motor_alpha));
            m[0].store(self.m0, i);
            m[1].store(self.m1, i);
            m[2].store(self.m2, i);
            m[3].store(self.m3, i);
            let (acc, tau, shaft) = rotor_forces(
                vel,
                w[0],
                w[1],
                &t,
                &m,
                c,
                tscale,
                prm(self.mass_inv, |p| p.mass_inv),
            );
            if let Some(el) = &c.elec {
                el.esc_input_w(&m, &shaft).store(self.pwr, i);
            }
            (acc, tau)
        } else {
            ideal_forces(a, c, prm(self.acc_max, |p| p.ideal_acc_max), tscale)
        };
        let mut pos = [ld(self.px), ld(self.py), ld(self.pz)];
        pos[0].store(self.ox, i);
        pos[1].store(self.oy, i);
        pos[2].store(self.oz, i);
        let inertia = [
            prm(self.ix, |p| p.inertia[0]),
            prm(self.iy, |p| p.inertia[1]),
            prm(self.iz, |p| p.inertia[2]),
        ];
        let inertia_inv = [
            prm(self.jx, |p| p.inertia_inv[0]),
            prm(self.jy, |p| p.inertia_inv[1]),
            prm(self.jz, |p| p.inertia_inv[2]),
        ];
        integrate(
            &mut pos,
            &mut vel,
            &mut e,
            &mut w,
            acc,
            tau,
            inertia,
            inertia_inv,
            &t,
            c.g,
            dt,
        );
        pos[0].store(self.px, i);
        pos[1].store(self.py, i);
        pos[2].store(self.pz, i);
        vel[0].store(self.vx, i);
        vel[1].store(self.vy, i);
        vel[2].store(self.vz, i);
        e[0].store(self.phi, i);
        e[1].store(self.theta, i);
        e[2].store(self.psi, i);
        w[0].store(self.wp, i);
        w[1].store(self.wq, i);
        w[2].store(self.wr, i);
        let (_, cf) = crate::fastmath::sin_cos(e[0]);
        let (_, ct) = crate::fastmath::sin_cos(e[1]);
        (ct * cf).store(self.tilt, i);
    }
}
