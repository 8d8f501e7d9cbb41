//! The rotor table in the simulator's own layout: the same nodes and the same bilinear
//! arithmetic as `flyby_rotor::RotorTable::lookup` (a test checks bit equality), written
//! branch-free with separate thrust and torque arrays so it inlines into the batched step and
//! vectorises (gathers) across environments.

use flyby_rotor::RotorTable;

use crate::lanes::Real;

#[derive(Clone, Debug)]
pub(crate) struct SimTable {
    pub(crate) v0: f32,
    pub(crate) v1: f32,
    pub(crate) v2: f32,
    pub(crate) v3: f32,
    pub(crate) inv_coarse: f32,
    pub(crate) inv_fine: f32,
    pub(crate) base1: f32,
    pub(crate) base2: f32,
    pub(crate) x_max: f32,
    pub(crate) i_max: i32,
    pub(crate) y_max: f32,
    pub(crate) j_max: i32,
    pub(crate) n_omega: usize,
    pub(crate) inv_domega: f32,
    pub(crate) omega_max: f32,
    pub(crate) thrust: Vec<f32>,
    pub(crate) torque: Vec<f32>,
}

impl SimTable {
    /// `None` if the table's spec or nodes are inconsistent.
    pub(crate) fn new(t: &RotorTable) -> Option<SimTable> {
        let spec = t.spec();
        let [a, b, _] = spec.validate().ok()?;
        let n_v = spec.v_nodes().ok()?.len();
        let n_omega = spec.omega_cells + 1;
        let mut thrust = Vec::with_capacity(n_v * n_omega);
        let mut torque = Vec::with_capacity(n_v * n_omega);
        for i in 0..n_v {
            for j in 0..n_omega {
                let [th, tq] = t.node(i, j)?;
                thrust.push(th);
                torque.push(tq);
            }
        }
        Some(SimTable {
            v0: spec.v_min as f32,
            v1: spec.v_fine_lo as f32,
            v2: spec.v_fine_hi as f32,
            v3: spec.v_max as f32,
            inv_coarse: (1.0 / spec.dv_coarse) as f32,
            inv_fine: (1.0 / spec.dv_fine) as f32,
            base1: a as f32,
            base2: (a + b) as f32,
            x_max: (n_v - 1) as f32,
            i_max: (n_v - 2) as i32,
            y_max: (n_omega - 1) as f32,
            j_max: (n_omega - 2) as i32,
            n_omega,
            inv_domega: (spec.omega_cells as f64 / spec.omega_max) as f32,
            omega_max: spec.omega_max as f32,
            thrust,
            torque,
        })
    }

    /// (thrust N, torque N m) at axial inflow `v` (m/s) and rotor speed `w` (rad/s).
    #[inline(always)]
    pub(crate) fn lookup<R: Real>(&self, v: R, w: R) -> (R, R) {
        let sp = R::splat;
        let v = v.max(sp(self.v0)).min(sp(self.v3));
        let xa = (v - sp(self.v0)) * sp(self.inv_coarse);
        let xb = sp(self.base1) + (v - sp(self.v1)) * sp(self.inv_fine);
        let xc = sp(self.base2) + (v - sp(self.v2)) * sp(self.inv_coarse);
        let x = R::select(v.lt(sp(self.v1)), xa, R::select(v.lt(sp(self.v2)), xb, xc));
        let x = x.max(sp(0.0)).min(sp(self.x_max));
        let i = R::i_clamp(x.to_i(), 0, self.i_max);
        let tx = x - R::i_to_f(i);
        let y = (w.max(sp(0.0)).min(sp(self.omega_max)) * sp(self.inv_domega))
            .max(sp(0.0))
            .min(sp(self.y_max));
        let j = R::i_clamp(y.to_i(), 0, self.j_max);
        let ty = y - R::i_to_f(j);
        let k = R::i_mad(i, self.n_omega as i32, j);
        let n = self.n_omega;
        debug_assert!(self.thrust.len() == self.torque.len());
        let lerp2 = |d: &[f32]| {
            // SAFETY: 0 <= i <= n_v - 2 and 0 <= j <= n_omega - 2 by the clamps above, so
            // k + n + 1 <= n_v * n_omega - 1, and both arrays hold n_v * n_omega values
            // (built in `new`). Unchecked loads let the batched step vectorise.
            let (p00, p01, p10, p11) = unsafe {
                (
                    R::gather(d, k, 0),
                    R::gather(d, k, 1),
                    R::gather(d, k, n),
                    R::gather(d, k, n + 1),
                )
            };
            let a = p00 + ty * (p01 - p00);
            let b = p10 + ty * (p11 - p10);
            a + tx * (b - a)
        };
        (lerp2(&self.thrust), lerp2(&self.torque))
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};

    #[test]
    fn same_bits_as_the_rotor_crate_lookup() {
        let rotor = flyby_rotor::Rotor::apc_10x4_7();
        let spec = flyby_rotor::TableSpec {
            omega_cells: 16,
            ..flyby_rotor::TableSpec::for_rotor(&rotor)
        };
        let t = flyby_rotor::RotorTable::build(&rotor, &spec).unwrap();
        let s = super::SimTable::new(&t).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..200_000 {
            let v = rng.random_range(-15.0..35.0f32);
            let w = rng.random_range(-50.0..(t.omega_max() * 1.1));
            let (a, b) = (t.lookup(v, w), s.lookup::<f32>(v, w));
            assert_eq!(a.0.to_bits(), b.0.to_bits(), "thrust at ({v}, {w})");
            assert_eq!(a.1.to_bits(), b.1.to_bits(), "torque at ({v}, {w})");
        }
        for v in [-10.0, -2.0, 0.0, 2.0, 30.0, 0.125, -0.125] {
            for w in [0.0, 100.0, t.omega_max()] {
                assert_eq!(t.lookup(v, w), s.lookup::<f32>(v, w));
            }
        }
    }
}
