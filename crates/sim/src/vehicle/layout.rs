//! Rotor placement and the allocation (mixer) matrix.
//!
//! Effectiveness `B` maps rotor thrusts `f` to `[T, tau_x, tau_y, tau_z]`:
//! row 0 all ones, row 1 `y_i`, row 2 `-x_i` (from `r x F` with `F` along body z), row 3
//! `s_i * kappa` where `s_i = +1` means rotor i's drag torque on the body points along +z and
//! `kappa` is the torque-to-thrust ratio. The allocation matrix is `A = B^-1`. With the +
//! layout numbering below, `B` is exactly the paper's eq. 5 (`tau_x = l (f1 - f3)`,
//! `tau_y = l (f2 - f4)`, `tau_z = c (f1 - f2 + f3 - f4)`).

use serde::{Deserialize, Serialize};

/// Arm arrangement seen from above.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// Arms at 45, 135, 225, 315 degrees (front-left, back-left, back-right, front-right).
    X,
    /// Arms at 90, 180, 270, 0 degrees (left, back, right, front), the paper's eq. 5 numbering.
    Plus,
}

/// Spin sign of each rotor: drag torque on the body along +z (+1) or -z (-1).
pub(crate) const SPIN: [f64; 4] = [1.0, -1.0, 1.0, -1.0];

impl Layout {
    /// Rotor positions (x, y) in the body frame for arm length `l`, m.
    pub fn rotor_xy(self, l: f64) -> [[f64; 2]; 4] {
        let deg: [f64; 4] = match self {
            Layout::X => [45.0, 135.0, 225.0, 315.0],
            Layout::Plus => [90.0, 180.0, 270.0, 0.0],
        };
        deg.map(|d| {
            let a = d.to_radians();
            // exact zeros / ones for the axis-aligned arms
            let (s, c) = match d as i32 {
                0 => (0.0, 1.0),
                90 => (1.0, 0.0),
                180 => (0.0, -1.0),
                270 => (-1.0, 0.0),
                _ => a.sin_cos(),
            };
            [l * c, l * s]
        })
    }

    /// Distance between neighbouring rotor hubs for arm length `l`, m.
    pub fn neighbour_distance(self, l: f64) -> f64 {
        l * std::f64::consts::SQRT_2
    }
}

/// Effectiveness matrix `B` (rows T, tau_x, tau_y, tau_z; columns rotors).
pub fn effectiveness(xy: &[[f64; 2]; 4], kappa: f64) -> [[f64; 4]; 4] {
    let mut b = [[0.0; 4]; 4];
    for i in 0..4 {
        b[0][i] = 1.0;
        b[1][i] = xy[i][1];
        b[2][i] = -xy[i][0];
        b[3][i] = SPIN[i] * kappa;
    }
    b
}

/// Inverse of a 4x4 matrix by Gauss-Jordan with partial pivoting; `None` if singular.
pub fn invert4(m: &[[f64; 4]; 4]) -> Option<[[f64; 4]; 4]> {
    let mut a = *m;
    let mut inv = [[0.0; 4]; 4];
    for (i, row) in inv.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for col in 0..4 {
        let piv = (col..4).max_by(|&r1, &r2| a[r1][col].abs().total_cmp(&a[r2][col].abs()))?;
        if a[piv][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, piv);
        inv.swap(col, piv);
        let d = a[col][col];
        for k in 0..4 {
            a[col][k] /= d;
            inv[col][k] /= d;
        }
        for r in 0..4 {
            if r != col {
                let f = a[r][col];
                if f != 0.0 {
                    for k in 0..4 {
                        a[r][k] -= f * a[col][k];
                        inv[r][k] -= f * inv[col][k];
                    }
                }
            }
        }
    }
    Some(inv)
}
