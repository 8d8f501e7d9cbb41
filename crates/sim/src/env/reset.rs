//! Resets: a lane's new episode (level, drawn parameters, spawn state, first target) from its
//! own random stream.

use rand::Rng;

use super::Ctx;
use super::state::Chunk;
use super::task_rt::dot;
use crate::dynamics::RigidState;
use crate::task::TaskKind;

impl Chunk {
    pub(super) fn new(base: usize, len: usize, ctx: &Ctx<'_>) -> Chunk {
        let mut ch = Chunk::zeroed(base, len);
        for i in 0..len {
            ch.reset_lane(i, ctx);
        }
        ch
    }

    /// Starts a new episode in lane i: level, parameters, initial state, first target.
    pub(super) fn reset_lane(&mut self, i: usize, ctx: &Ctx<'_>) {
        let task = ctx.task;
        // episode e of env k draws from ChaCha8(seed), stream k, word position e * 2^32: no
        // per-env generator state to keep in memory, and independent of batch and threads
        let mut rng = ctx.base_rng.clone();
        rng.set_stream((self.base + i) as u64);
        rng.set_word_pos(u128::from(self.episodes[i]) << 32);
        self.episodes[i] = self.episodes[i].wrapping_add(1);
        let mut u = |lo: f32, hi: f32| lo + (hi - lo) * rng.random::<f32>();
        let level = ctx.level.min(task.levels.len() - 1);
        let params = if ctx.dr_on {
            let d = ctx.dr;
            let mut s = |f: f64| 1.0 + f64::from(u(-1.0, 1.0)) * f;
            let (ms, is, ts, th) = (
                s(d.mass_frac),
                s(d.inertia_frac),
                s(d.motor_tau_frac),
                s(d.thrust_frac),
            );
            ctx.nominal.params(ms, is, ts, th)
        } else {
            ctx.nominal_params
        };
        let mut ball = |r: f32| -> [f32; 3] {
            if r <= 0.0 {
                return [0.0; 3];
            }
            loop {
                let x = [u(-1.0, 1.0), u(-1.0, 1.0), u(-1.0, 1.0)];
                if dot(x, x) <= 1.0 {
                    return x.map(|c| c * r);
                }
            }
        };
        let dp = ball(task.spawn_pos);
        let dv = ball(task.spawn_vel);
        let dw = ball(task.spawn_rate);
        let tilt = u(0.0, task.spawn_tilt);
        let az = u(0.0, std::f32::consts::TAU);
        let yaw = u(-task.spawn_yaw, task.spawn_yaw);
        let heading = u(0.0, std::f32::consts::TAU);
        let (st, ct) = tilt.sin_cos();
        let (sa, ca) = az.sin_cos();
        let phi = (-st * sa).clamp(-1.0, 1.0).asin();
        let theta = (st * ca).atan2(ct);
        let c = task.spawn_c;
        let w = ctx.c.hover_omega;
        let s = RigidState {
            pos: [c[0] + dp[0], c[1] + dp[1], c[2] + dp[2]],
            vel: dv,
            euler: [phi, theta, yaw],
            rates: dw,
            motors: [w; 4],
        };
        self.store(i, &s);
        self.set_params(i, &params);
        let lv = &task.levels[level];
        self.l_alpha[i] = lv.alpha;
        self.l_thr[i] = lv.threshold;
        self.l_wbase[i] = lv.w_base;
        self.l_special[i] = if lv.special { 1.0 } else { 0.0 };
        let target = match task.kind {
            TaskKind::Reach => {
                let (sh, chh) = heading.sin_cos();
                [c[0] + task.reach_d * chh, c[1] + task.reach_d * sh, c[2]]
            }
            _ => lv.targets[0],
        };
        [self.tgx[i], self.tgy[i], self.tgz[i]] = target;
        // the reference path: the hold point itself, or spawn -> first target -> ...
        [self.lgx[i], self.lgy[i], self.lgz[i]] = if task.kind == TaskKind::Hover { target } else { c };
        self.cmin[i] = 1.0;
        self.energy_j[i] = 0.0;
        self.d2_sum[i] = 0.0;
        self.t[i] = 0;
        self.wpi[i] = 0;
        self.hold[i] = 0;
        self.level[i] = level as u32;
        self.ret[i] = 0.0;
    }
}
