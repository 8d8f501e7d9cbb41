//! Observations (eq. 32): one lane, or every lane 8 at a time.

use super::state::Chunk;
use super::task_rt::{dot, sub};
use crate::OBS_DIM;
use crate::lanes::{F8, Real, W};
use crate::reward;

impl Chunk {
    pub(super) fn write_obs(&self, i: usize, o: &mut [f32]) {
        let p = [self.px[i], self.py[i], self.pz[i]];
        let d = sub([self.tgx[i], self.tgy[i], self.tgz[i]], p);
        let inv = 1.0 / (dot(d, d).sqrt() + reward::EPS);
        o[..OBS_DIM].copy_from_slice(&[
            p[0],
            p[1],
            p[2],
            self.vx[i],
            self.vy[i],
            self.vz[i],
            self.phi[i],
            self.theta[i],
            self.psi[i],
            self.wp[i],
            self.wq[i],
            self.wr[i],
            d[0] * inv,
            d[1] * inv,
            d[2] * inv,
            self.wpi[i] as f32,
        ]);
    }

    /// Observations of every lane (eq. 32), 8 lanes at a time; `events` rewrites the lanes
    /// whose target changed or that were reset.
    #[inline(always)]
    pub(super) fn observe_lanes(&self, obs: &mut [f32]) {
        #[inline(always)]
        fn lanes<R: Real>(c: &Chunk, i: usize, obs: &mut [f32]) {
            let ld = |s: &[f32]| R::load(s, i);
            let p = [ld(&c.px), ld(&c.py), ld(&c.pz)];
            let tg = [ld(&c.tgx), ld(&c.tgy), ld(&c.tgz)];
            let d = [tg[0] - p[0], tg[1] - p[1], tg[2] - p[2]];
            let inv = R::splat(1.0) / (reward::dot(d, d).sqrt() + R::splat(reward::EPS));
            let vals = [
                p[0],
                p[1],
                p[2],
                ld(&c.vx),
                ld(&c.vy),
                ld(&c.vz),
                ld(&c.phi),
                ld(&c.theta),
                ld(&c.psi),
                ld(&c.wp),
                ld(&c.wq),
                ld(&c.wr),
                d[0] * inv,
                d[1] * inv,
                d[2] * inv,
                R::load_u32(&c.wpi, i),
            ];
            for (k, v) in vals.into_iter().enumerate() {
                v.store_strided(obs, i, OBS_DIM, k);
            }
        }
        let n = self.len;
        let mut i = 0;
        while i + W <= n {
            lanes::<F8>(self, i, obs);
            i += W;
        }
        while i < n {
            lanes::<f32>(self, i, obs);
            i += 1;
        }
    }
}
