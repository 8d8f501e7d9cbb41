//! The per-environment state, structure-of-arrays by chunk: every field is declared once, in
//! the [`soa_state!`] invocation below, which generates the [`Chunk`] struct, its zeroed
//! constructor, the field counts and the [`PhysSlices`] view of the physics pass.

use super::EpisodeSummary;
use crate::dynamics::{Params, RigidState};

/// Declares the state fields once and derives from that one list: [`Chunk`] (a `Vec` per
/// field), [`Chunk::zeroed`], [`F32_FIELDS`] / [`U32_FIELDS`] and [`PhysSlices`] (the rigid
/// body and rotor speeds mutable, the per-episode parameters read-only, with the step's
/// scratch) built by [`Chunk::phys_slices`].
macro_rules! soa_state {
    (
        rigid: [$($r:ident),* $(,)?],
        params: [$($p:ident),* $(,)?],
        episode: [$($e:ident),* $(,)?],
        accum: [$($a:ident),* $(,)?],
        counters: [$($(#[$cm:meta])* $c:ident),* $(,)?] $(,)?
    ) => {
        /// Structure-of-arrays state of up to CHUNK environments.
        #[derive(Clone)]
        pub(super) struct Chunk {
            pub(super) base: usize,
            pub(super) len: usize,
            $(pub(super) $r: Vec<f32>,)*
            $(pub(super) $p: Vec<f32>,)*
            $(pub(super) $e: Vec<f32>,)*
            $(pub(super) $a: Vec<f64>,)*
            $($(#[$cm])* pub(super) $c: Vec<u32>,)*
            pub(super) finished: Vec<EpisodeSummary>,
        }

        /// f32 fields of one environment's state.
        pub(super) const F32_FIELDS: usize = [$(stringify!($r),)* $(stringify!($p),)* $(stringify!($e),)*].len();
        /// f64 fields (the flight-metric accumulators) of one environment's state.
        pub(super) const F64_FIELDS: usize = [$(stringify!($a),)*].len();
        /// u32 fields of one environment's state.
        pub(super) const U32_FIELDS: usize = [$(stringify!($c),)*].len();

        /// The chunk fields the physics pass reads and writes, and the step's scratch it fills.
        pub(super) struct PhysSlices<'a> {
            $(pub(super) $r: &'a mut [f32],)*
            $(pub(super) $p: &'a [f32],)*
            /// cos(phi) cos(theta) after the step (for the tilt crash test).
            pub(super) tilt: &'a mut [f32],
            /// Position before the step.
            pub(super) ox: &'a mut [f32],
            pub(super) oy: &'a mut [f32],
            pub(super) oz: &'a mut [f32],
            /// Electrical power into the motors (ESC input, W) over the step; 0 without an
            /// electrical drive.
            pub(super) pwr: &'a mut [f32],
        }

        impl Chunk {
            pub(super) fn zeroed(base: usize, len: usize) -> Chunk {
                Chunk {
                    base,
                    len,
                    $($r: vec![0.0; len],)*
                    $($p: vec![0.0; len],)*
                    $($e: vec![0.0; len],)*
                    $($a: vec![0.0; len],)*
                    $($c: vec![0; len],)*
                    finished: Vec::new(),
                }
            }

            /// The physics pass's view of this chunk and of the step's scratch.
            #[inline(always)]
            pub(super) fn phys_slices<'a>(
                &'a mut self,
                tilt: &'a mut [f32],
                ox: &'a mut [f32],
                oy: &'a mut [f32],
                oz: &'a mut [f32],
                pwr: &'a mut [f32],
            ) -> PhysSlices<'a> {
                PhysSlices {
                    $($r: &mut self.$r,)*
                    $($p: &self.$p,)*
                    tilt,
                    ox,
                    oy,
                    oz,
                    pwr,
                }
            }
        }
    };
}

// Fields, in groups: rigid body (eq. 1) and rotor speeds; per-episode physical parameters
// (domain randomisation); per-episode level parameters (Table II) and the special-term switch
// (0 or 1), current target, episode return, the lowest cos(tilt) so far and the start of the
// current leg of the reference path; the flight-metric sums (f64: an episode may run 10^6
// steps); the counters. The scratch of one step lives on the stack (`Scratch`).
#[rustfmt::skip]
soa_state!(
    rigid: [px, py, pz, vx, vy, vz, phi, theta, psi, wp, wq, wr, m0, m1, m2, m3],
    params: [mass_inv, acc_max, ix, iy, iz, jx, jy, jz, alpha, tscale],
    episode: [l_alpha, l_thr, l_wbase, l_special, tgx, tgy, tgz, ret, cmin, lgx, lgy, lgz],
    accum: [energy_j, d2_sum],
    counters: [
        t, wpi, level, hold,
        /// Episodes started so far (selects the random stream position of the next one).
        episodes,
    ],
);

impl Chunk {
    pub(super) fn load(&self, i: usize) -> RigidState {
        RigidState {
            pos: [self.px[i], self.py[i], self.pz[i]],
            vel: [self.vx[i], self.vy[i], self.vz[i]],
            euler: [self.phi[i], self.theta[i], self.psi[i]],
            rates: [self.wp[i], self.wq[i], self.wr[i]],
            motors: [self.m0[i], self.m1[i], self.m2[i], self.m3[i]],
        }
    }

    pub(super) fn store(&mut self, i: usize, s: &RigidState) {
        [self.px[i], self.py[i], self.pz[i]] = s.pos;
        [self.vx[i], self.vy[i], self.vz[i]] = s.vel;
        [self.phi[i], self.theta[i], self.psi[i]] = s.euler;
        [self.wp[i], self.wq[i], self.wr[i]] = s.rates;
        [self.m0[i], self.m1[i], self.m2[i], self.m3[i]] = s.motors;
    }

    pub(super) fn set_params(&mut self, i: usize, p: &Params) {
        self.mass_inv[i] = p.mass_inv;
        self.acc_max[i] = p.ideal_acc_max;
        [self.ix[i], self.iy[i], self.iz[i]] = p.inertia;
        [self.jx[i], self.jy[i], self.jz[i]] = p.inertia_inv;
        self.alpha[i] = p.motor_alpha;
        self.tscale[i] = p.thrust_scale;
    }
}
