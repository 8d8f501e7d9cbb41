//! The task in the form the step reads: levels, targets and gates in f32, thresholds, bounds
//! and spawn ranges (the episode length and spawn scale already applied).

use super::EnvConfig;
use crate::task::{Task, TaskKind};

#[derive(Clone, Debug)]
pub(super) struct GateRt {
    pub(super) c: [f32; 3],
    pub(super) n: [f32; 3],
    pub(super) ey: [f32; 3],
    pub(super) ez: [f32; 3],
    pub(super) half_w: f32,
    pub(super) half_h: f32,
}

#[derive(Clone, Debug)]
pub(super) struct LevelRt {
    pub(super) targets: Vec<[f32; 3]>,
    pub(super) gates: Vec<GateRt>,
    pub(super) threshold: f32,
    pub(super) w_base: f32,
    pub(super) alpha: f32,
    pub(super) special: bool,
    pub(super) success: f32,
}

#[derive(Clone, Debug)]
pub(super) struct TaskRt {
    pub(super) kind: TaskKind,
    pub(super) levels: Vec<LevelRt>,
    pub(super) t_max: u32,
    pub(super) v_opt: f32,
    pub(super) b_final: f32,
    pub(super) h_target: f32,
    pub(super) crash_penalty: f32,
    pub(super) bmin: [f32; 3],
    pub(super) bmax: [f32; 3],
    pub(super) cos_tilt_max: f32,
    pub(super) max_rate2: f32,
    pub(super) reach_d: f32,
    pub(super) hold_r: f32,
    pub(super) hold_v: f32,
    pub(super) hold_steps: u32,
    pub(super) spawn_c: [f32; 3],
    pub(super) spawn_pos: f32,
    pub(super) spawn_vel: f32,
    pub(super) spawn_tilt: f32,
    pub(super) spawn_yaw: f32,
    pub(super) spawn_rate: f32,
}

pub(super) fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub(super) fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl TaskRt {
    pub(super) fn new(task: &Task, cfg: &EnvConfig) -> TaskRt {
        let s = &task.spec;
        let f3 = |a: [f64; 3]| a.map(|x| x as f32);
        let levels = s
            .level
            .iter()
            .map(|l| {
                let gates = match l.gates {
                    Some(n) => s.gate[..n]
                        .iter()
                        .map(|g| {
                            let (sy, cy) = g.yaw_deg.to_radians().sin_cos();
                            let (sp, cp) = g.pitch_deg.to_radians().sin_cos();
                            let n = [cy * cp, sy * cp, sp];
                            let ey = [-sy, cy, 0.0];
                            // ez = n x ey
                            let ez = [
                                n[1] * ey[2] - n[2] * ey[1],
                                n[2] * ey[0] - n[0] * ey[2],
                                n[0] * ey[1] - n[1] * ey[0],
                            ];
                            let k = l.opening_scale.unwrap_or(1.0);
                            GateRt {
                                c: f3(g.center_m),
                                n: f3(n),
                                ey: f3(ey),
                                ez: f3(ez),
                                half_w: (0.5 * g.width_m * k) as f32,
                                half_h: (0.5 * g.height_m * k) as f32,
                            }
                        })
                        .collect(),
                    None => Vec::new(),
                };
                let targets = if gates.is_empty() {
                    l.waypoints.iter().map(|w| f3(*w)).collect()
                } else {
                    gates.iter().map(|g: &GateRt| g.c).collect()
                };
                LevelRt {
                    targets,
                    gates,
                    threshold: l.waypoint_threshold_m as f32,
                    w_base: l.waypoint_reward as f32,
                    alpha: l.progress_scale as f32,
                    special: l.special,
                    success: l.success_threshold as f32,
                }
            })
            .collect();
        let hold = s.hold.clone();
        let k = cfg.randomization.init_scale;
        TaskRt {
            kind: s.kind,
            levels,
            t_max: cfg.episode_steps.unwrap_or(s.episode_steps),
            v_opt: s.v_opt_m_s as f32,
            b_final: s.final_bonus as f32,
            h_target: s.height_target_m as f32,
            crash_penalty: s.crash_penalty as f32,
            bmin: f3(s.bounds_min_m),
            bmax: f3(s.bounds_max_m),
            cos_tilt_max: s.max_tilt_deg.to_radians().cos() as f32,
            max_rate2: (s.max_rate_rad_s * s.max_rate_rad_s) as f32,
            reach_d: s.reach_distance_m.unwrap_or(0.0) as f32,
            hold_r: hold.as_ref().map_or(0.0, |h| h.radius_m as f32),
            hold_v: hold.as_ref().map_or(0.0, |h| h.speed_m_s as f32),
            hold_steps: hold.as_ref().map_or(1, |h| h.steps),
            spawn_c: f3(s.spawn.center_m),
            spawn_pos: (s.spawn.pos_radius_m * k) as f32,
            spawn_vel: (s.spawn.vel_radius_m_s * k) as f32,
            spawn_tilt: (s.spawn.tilt_max_deg.to_radians() * k).min(s.max_tilt_deg.to_radians() * 0.99)
                as f32,
            spawn_yaw: (s.spawn.yaw_max_deg.to_radians() * k).min(std::f64::consts::PI) as f32,
            spawn_rate: (s.spawn.rate_max_rad_s * k) as f32,
        }
    }
}

/// Did the segment p0 -> p1 cross the gate plane along its normal inside the opening?
#[inline(always)]
/// Squared distance from `p` to the segment `a`-`b` (to the point `a` when they coincide).
pub(super) fn segment_distance_sq(p: [f32; 3], a: [f32; 3], b: [f32; 3]) -> f32 {
    let (ab, ap) = (sub(b, a), sub(p, a));
    let len2 = dot(ab, ab);
    let s = if len2 > 0.0 {
        (dot(ap, ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let d = [ap[0] - s * ab[0], ap[1] - s * ab[1], ap[2] - s * ab[2]];
    dot(d, d)
}

pub(super) fn gate_passed(g: &GateRt, p0: [f32; 3], p1: [f32; 3]) -> bool {
    let s0 = dot(g.n, sub(p0, g.c));
    let s1 = dot(g.n, sub(p1, g.c));
    if !(s0 < 0.0 && s1 >= 0.0) {
        return false;
    }
    let lam = s0 / (s0 - s1);
    let x = [
        p0[0] + lam * (p1[0] - p0[0]),
        p0[1] + lam * (p1[1] - p0[1]),
        p0[2] + lam * (p1[2] - p0[2]),
    ];
    let rel = sub(x, g.c);
    dot(rel, g.ey).abs() <= g.half_w && dot(rel, g.ez).abs() <= g.half_h
}
