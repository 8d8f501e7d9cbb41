// The batched environment step (flyby_sim::BatchEnv) for K agents x N envs, one invocation
// per env. env.rs prepends the constants (sizes, switches, layout offsets of `cd`, and every
// floating-point constant of the CPU kernel written as its exact value).
//
// The CPU sources this follows, operation by operation: dynamics/mod.rs (motor_step,
// rotor_forces, ideal_forces, integrate, wrap_pi), dynamics/table.rs (lookup),
// vehicle/mod.rs (inverse_lookup), fastmath.rs (sin_cos, exp), reward.rs (step_reward) and
// env/mod.rs (rewards, events, reset_lane, write_obs, gate_passed).

@group(0) @binding(0) var<storage, read> cd: array<u32>;
@group(0) @binding(1) var<storage, read_write> st: array<f32>;
@group(0) @binding(2) var<storage, read_write> ist: array<u32>;
@group(0) @binding(3) var<storage, read_write> drp: array<f32>;
@group(0) @binding(4) var<storage, read> act: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> obs: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> fobs: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> rew: array<f32>;
@group(0) @binding(8) var<storage, read_write> flg: array<u32>;
@group(0) @binding(9) var<storage, read_write> ep: array<atomic<u32>>;

// f32 state fields, [field][TOTAL]
const S_PX: u32 = 0u;
const S_PY: u32 = 1u;
const S_PZ: u32 = 2u;
const S_VX: u32 = 3u;
const S_VY: u32 = 4u;
const S_VZ: u32 = 5u;
const S_PHI: u32 = 6u;
const S_THETA: u32 = 7u;
const S_PSI: u32 = 8u;
const S_WP: u32 = 9u;
const S_WQ: u32 = 10u;
const S_WR: u32 = 11u;
const S_M0: u32 = 12u;
const S_TGX: u32 = 16u;
const S_TGY: u32 = 17u;
const S_TGZ: u32 = 18u;
const S_RET: u32 = 19u;
// u32 state fields
const I_T: u32 = 0u;
const I_WPI: u32 = 1u;
const I_LEVEL: u32 = 2u;
const I_HOLD: u32 = 3u;
const I_EPIS: u32 = 4u;
// randomised parameters (only with DR_ON)
const D_MINV: u32 = 0u;
const D_ACC: u32 = 1u;
const D_I: u32 = 2u;
const D_J: u32 = 5u;
const D_ALPHA: u32 = 8u;
const D_TSCALE: u32 = 9u;

const KIND_HOVER: u32 = 0u;
const KIND_REACH: u32 = 1u;
const KIND_WAYPOINTS: u32 = 2u;
const KIND_GATES: u32 = 3u;

fn cf(i: u32) -> f32 {
    return bitcast<f32>(cd[i]);
}
fn cv3(i: u32) -> vec3<f32> {
    return vec3<f32>(cf(i), cf(i + 1u), cf(i + 2u));
}
fn ld(f: u32, i: u32) -> f32 {
    return st[f * TOTAL + i];
}
fn sv(f: u32, i: u32, v: f32) {
    st[f * TOTAL + i] = v;
}
fn ild(f: u32, i: u32) -> u32 {
    return ist[f * TOTAL + i];
}
fn isv(f: u32, i: u32, v: u32) {
    ist[f * TOTAL + i] = v;
}
fn dot3(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}
// f32::max / f32::min of the CPU with NaN losing (the action clip)
fn fmax_nan(x: f32, lo: f32) -> f32 {
    return select(lo, x, x > lo);
}
fn fmin_nan(x: f32, hi: f32) -> f32 {
    return select(hi, x, x < hi);
}

// ---- fastmath.rs ----
fn sin_cos(x: f32) -> vec2<f32> {
    let k = round(x * C_FRAC_2_PI);
    let r = ((x - k * C_PIO2_1) - k * C_PIO2_2) - k * C_PIO2_3;
    let z = r * r;
    let s = r + r * z * (C_S1 + z * (C_S2 + z * C_S3));
    let c = 1.0 - 0.5 * z + z * z * (C_C1 + z * (C_C2 + z * C_C3));
    let q = i32(k);
    let swap = (q & 1) != 0;
    let s0 = select(s, c, swap);
    let c0 = select(c, s, swap);
    let sn = select(s0, -s0, (q & 2) != 0);
    let cs = select(c0, -c0, ((q + 1) & 2) != 0);
    return vec2<f32>(sn, cs);
}

fn fexp(x0: f32) -> f32 {
    let x = min(max(x0, -87.0), 88.0);
    let k = round(x * C_LOG2_E);
    let r = (x - k * C_EXP_C1) - k * C_EXP_C2;
    let p = ((((C_E0 * r + C_E1) * r + C_E2) * r + C_E3) * r + C_E4) * r + 0.5;
    let y = p * r * r + r + 1.0;
    return y * bitcast<f32>((i32(k) + 127) << 23u);
}

fn wrap_pi(x: f32) -> f32 {
    let k = round(x * C_INV_TAU);
    return x - k * C_TAU;
}

// Cephes asinf / atanf (the CPU's reset uses libm; these agree to a few 1e-8)
fn asin_f(x: f32) -> f32 {
    let a = abs(x);
    if (a < 1.0e-4) {
        return x;
    }
    var z: f32;
    var y: f32;
    let big = a > 0.5;
    if (big) {
        z = 0.5 * (1.0 - a);
        y = sqrt(z);
    } else {
        y = a;
        z = a * a;
    }
    var p = ((((C_AS0 * z + C_AS1) * z + C_AS2) * z + C_AS3) * z + C_AS4) * z * y + y;
    if (big) {
        p = C_PIO2 - (p + p);
    }
    return select(p, -p, x < 0.0);
}

fn atan_f(xx: f32) -> f32 {
    var x = abs(xx);
    var y0 = 0.0;
    if (x > C_TAN3PIO8) {
        y0 = C_PIO2;
        x = -1.0 / x;
    } else if (x > C_TANPIO8) {
        y0 = C_PIO4;
        x = (x - 1.0) / (x + 1.0);
    }
    let z = x * x;
    let y = y0 + ((((C_AT0 * z + C_AT1) * z + C_AT2) * z + C_AT3) * z * x + x);
    return select(y, -y, xx < 0.0);
}

fn atan2_f(y: f32, x: f32) -> f32 {
    if (x > 0.0) {
        return atan_f(y / x);
    }
    if (x < 0.0) {
        return atan_f(y / x) + select(-C_PI, C_PI, y >= 0.0);
    }
    if (y > 0.0) {
        return C_PIO2;
    }
    if (y < 0.0) {
        return -C_PIO2;
    }
    return 0.0;
}

// ---- ChaCha8 (rand_chacha 0.9: key = seed, block counter = words 12-13, stream = 14-15) ----
var<private> rng_key: array<u32, 8>;
var<private> rng_buf: array<u32, 16>;
var<private> rng_idx: u32;
var<private> rng_blk_lo: u32;
var<private> rng_blk_hi: u32;
var<private> rng_nonce: u32;

fn rotl4(v: vec4<u32>, n: u32) -> vec4<u32> {
    return (v << vec4<u32>(n)) | (v >> vec4<u32>(32u - n));
}

fn chacha_block() {
    let a0 = vec4<u32>(0x61707865u, 0x3320646eu, 0x79622d32u, 0x6b206574u);
    let b0 = vec4<u32>(rng_key[0], rng_key[1], rng_key[2], rng_key[3]);
    let c0 = vec4<u32>(rng_key[4], rng_key[5], rng_key[6], rng_key[7]);
    let d0 = vec4<u32>(rng_blk_lo, rng_blk_hi, rng_nonce, 0u);
    var a = a0;
    var b = b0;
    var c = c0;
    var d = d0;
    for (var r = 0u; r < 4u; r++) {
        a += b; d = rotl4(d ^ a, 16u); c += d; b = rotl4(b ^ c, 12u);
        a += b; d = rotl4(d ^ a, 8u); c += d; b = rotl4(b ^ c, 7u);
        b = b.yzwx; c = c.zwxy; d = d.wxyz;
        a += b; d = rotl4(d ^ a, 16u); c += d; b = rotl4(b ^ c, 12u);
        a += b; d = rotl4(d ^ a, 8u); c += d; b = rotl4(b ^ c, 7u);
        b = b.wxyz; c = c.zwxy; d = d.yzwx;
    }
    a += a0;
    b += b0;
    c += c0;
    d += d0;
    for (var j = 0u; j < 4u; j++) {
        rng_buf[j] = a[j];
        rng_buf[4u + j] = b[j];
        rng_buf[8u + j] = c[j];
        rng_buf[12u + j] = d[j];
    }
    rng_blk_lo += 1u;
    if (rng_blk_lo == 0u) {
        rng_blk_hi += 1u;
    }
}

fn rng_start(ah: u32, stream: u32, episode: u32) {
    for (var j = 0u; j < 8u; j++) {
        rng_key[j] = cd[ah + A_KEY + j];
    }
    rng_nonce = stream;
    // word position episode * 2^32 = block episode * 2^28
    rng_blk_lo = episode << 28u;
    rng_blk_hi = episode >> 4u;
    rng_idx = 16u;
}

// rand 0.9's StandardUniform f32: (word >> 8) * 2^-24
fn rng_f32() -> f32 {
    if (rng_idx >= 16u) {
        chacha_block();
        rng_idx = 0u;
    }
    let w = rng_buf[rng_idx];
    rng_idx += 1u;
    return f32(w >> 8u) * C_INV_2_24;
}

fn uni(lo: f32, hi: f32) -> f32 {
    return lo + (hi - lo) * rng_f32();
}

fn ball(r: f32) -> vec3<f32> {
    if (r <= 0.0) {
        return vec3<f32>(0.0);
    }
    for (var k = 0u; k < BALL_TRIES; k++) {
        let x0 = uni(-1.0, 1.0);
        let x1 = uni(-1.0, 1.0);
        let x2 = uni(-1.0, 1.0);
        if (x0 * x0 + x1 * x1 + x2 * x2 <= 1.0) {
            return vec3<f32>(x0 * r, x1 * r, x2 * r);
        }
    }
    return vec3<f32>(0.0);
}

fn level_base(level: u32) -> u32 {
    return cd[T_LEVELS_OFF] + level * LEVEL_STRIDE;
}

// ---- observation (eq. 32) ----
fn write_obs_to(i: u32, final_: bool) {
    let p = vec3<f32>(ld(S_PX, i), ld(S_PY, i), ld(S_PZ, i));
    let tg = vec3<f32>(ld(S_TGX, i), ld(S_TGY, i), ld(S_TGZ, i));
    let d = tg - p;
    let inv = 1.0 / (sqrt(dot3(d, d)) + C_EPS);
    let o0 = vec4<f32>(p, ld(S_VX, i));
    let o1 = vec4<f32>(ld(S_VY, i), ld(S_VZ, i), ld(S_PHI, i), ld(S_THETA, i));
    let o2 = vec4<f32>(ld(S_PSI, i), ld(S_WP, i), ld(S_WQ, i), ld(S_WR, i));
    let o3 = vec4<f32>(d.x * inv, d.y * inv, d.z * inv, f32(ild(I_WPI, i)));
    if (final_) {
        fobs[4u * i] = o0;
        fobs[4u * i + 1u] = o1;
        fobs[4u * i + 2u] = o2;
        fobs[4u * i + 3u] = o3;
    } else {
        obs[4u * i] = o0;
        obs[4u * i + 1u] = o1;
        obs[4u * i + 2u] = o2;
        obs[4u * i + 3u] = o3;
    }
}

// ---- reset_lane ----
fn reset_env(i: u32, a: u32, e: u32) {
    let ah = AGENT_BASE + a * AGENT_STRIDE;
    let episode = ild(I_EPIS, i);
    rng_start(ah, e, episode);
    isv(I_EPIS, i, episode + 1u);
    let level = min(cd[T_CUR_LEVEL + a], cd[T_NLEVELS] - 1u);
    if (DR_ON) {
        let ms = 1.0 + uni(-1.0, 1.0) * cf(T_DR);
        let is_ = 1.0 + uni(-1.0, 1.0) * cf(T_DR + 1u);
        let ts = 1.0 + uni(-1.0, 1.0) * cf(T_DR + 2u);
        let th = 1.0 + uni(-1.0, 1.0) * cf(T_DR + 3u);
        let mk = cf(ah + A_MASS_KG);
        let m = mk * ms;
        drp[D_MINV * TOTAL + i] = 1.0 / m;
        drp[D_ACC * TOTAL + i] = 2.0 * cf(ah + A_G) * mk / m;
        for (var k = 0u; k < 3u; k++) {
            let ii = cf(ah + A_INERTIA_KG + k) * is_;
            drp[(D_I + k) * TOTAL + i] = ii;
            drp[(D_J + k) * TOTAL + i] = 1.0 / ii;
        }
        drp[D_ALPHA * TOTAL + i] = 1.0 - fexp(-cf(T_DT) / (cf(ah + A_MOTOR_TAU) * ts));
        drp[D_TSCALE * TOTAL + i] = th;
    }
    let dp = ball(cf(T_SPAWN_POS));
    let dv = ball(cf(T_SPAWN_VEL));
    let dw = ball(cf(T_SPAWN_RATE));
    let tilt = uni(0.0, cf(T_SPAWN_TILT));
    let az = uni(0.0, C_TAU);
    let sy = cf(T_SPAWN_YAW);
    let yaw = uni(-sy, sy);
    let heading = uni(0.0, C_TAU);
    let tc = sin_cos(tilt);
    let ac = sin_cos(az);
    let phi = asin_f(clamp(-tc.x * ac.x, -1.0, 1.0));
    let theta = atan2_f(tc.x * ac.y, tc.y);
    let c = cv3(T_SPAWN_C);
    let w = cf(ah + A_HOVER);
    sv(S_PX, i, c.x + dp.x);
    sv(S_PY, i, c.y + dp.y);
    sv(S_PZ, i, c.z + dp.z);
    sv(S_VX, i, dv.x);
    sv(S_VY, i, dv.y);
    sv(S_VZ, i, dv.z);
    sv(S_PHI, i, phi);
    sv(S_THETA, i, theta);
    sv(S_PSI, i, yaw);
    sv(S_WP, i, dw.x);
    sv(S_WQ, i, dw.y);
    sv(S_WR, i, dw.z);
    for (var k = 0u; k < 4u; k++) {
        sv(S_M0 + k, i, w);
    }
    var tg: vec3<f32>;
    if (KIND == KIND_REACH) {
        let hc = sin_cos(heading);
        let rd = cf(T_REACH_D);
        tg = vec3<f32>(c.x + rd * hc.y, c.y + rd * hc.x, c.z);
    } else {
        tg = cv3(cd[level_base(level) + L_TARGETS_OFF]);
    }
    sv(S_TGX, i, tg.x);
    sv(S_TGY, i, tg.y);
    sv(S_TGZ, i, tg.z);
    isv(I_T, i, 0u);
    isv(I_WPI, i, 0u);
    isv(I_HOLD, i, 0u);
    isv(I_LEVEL, i, level);
    sv(S_RET, i, 0.0);
}

fn env_index(gid: vec3<u32>, nw: vec3<u32>) -> u32 {
    return gid.x + gid.y * nw.x * 256u;
}

@compute @workgroup_size(256)
fn env_init(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = env_index(gid, nw);
    if (i >= TOTAL) {
        return;
    }
    let a = i / N;
    reset_env(i, a, i - a * N);
    write_obs_to(i, false);
}

@compute @workgroup_size(1)
fn env_tick() {
    atomicAdd(&ep[0], 1u);
}

// ---- the rotor table (dynamics/table.rs) ----
struct Tab {
    v0: f32,
    v1: f32,
    v2: f32,
    v3: f32,
    inv_coarse: f32,
    inv_fine: f32,
    base1: f32,
    base2: f32,
    x_max: f32,
    i_max: i32,
    y_max: f32,
    j_max: i32,
    n_omega: i32,
    inv_domega: f32,
    omega_max: f32,
    off: u32,
}

fn load_tab(ah: u32) -> Tab {
    let b = ah + A_TAB;
    return Tab(
        cf(b), cf(b + 1u), cf(b + 2u), cf(b + 3u), cf(b + 4u), cf(b + 5u), cf(b + 6u), cf(b + 7u),
        cf(b + 8u), bitcast<i32>(cd[b + 9u]), cf(b + 10u), bitcast<i32>(cd[b + 11u]),
        bitcast<i32>(cd[b + 12u]), cf(b + 13u), cf(b + 14u), cd[ah + A_TAB_OFF]
    );
}

// (thrust, torque); nodes interleaved (thrust, torque) at off + 2 (i n_omega + j)
fn lookup(tb: Tab, v_in: f32, w: f32) -> vec2<f32> {
    let v = min(max(v_in, tb.v0), tb.v3);
    let xa = (v - tb.v0) * tb.inv_coarse;
    let xb = tb.base1 + (v - tb.v1) * tb.inv_fine;
    let xc = tb.base2 + (v - tb.v2) * tb.inv_coarse;
    let x = min(max(select(select(xc, xb, v < tb.v2), xa, v < tb.v1), 0.0), tb.x_max);
    let i = clamp(i32(x), 0, tb.i_max);
    let tx = x - f32(i);
    let y = min(max(min(max(w, 0.0), tb.omega_max) * tb.inv_domega, 0.0), tb.y_max);
    let j = clamp(i32(y), 0, tb.j_max);
    let ty = y - f32(j);
    let k = u32(i * tb.n_omega + j);
    let b00 = tb.off + 2u * k;
    let b10 = b00 + 2u * u32(tb.n_omega);
    let p00 = vec2<f32>(cf(b00), cf(b00 + 1u));
    let p01 = vec2<f32>(cf(b00 + 2u), cf(b00 + 3u));
    let p10 = vec2<f32>(cf(b10), cf(b10 + 1u));
    let p11 = vec2<f32>(cf(b10 + 2u), cf(b10 + 3u));
    let ta = p00.x + ty * (p01.x - p00.x);
    let tb_ = p10.x + ty * (p11.x - p10.x);
    let qa = p00.y + ty * (p01.y - p00.y);
    let qb = p10.y + ty * (p11.y - p10.y);
    return vec2<f32>(ta + tx * (tb_ - ta), qa + tx * (qb - qa));
}

fn inverse_lookup(ah: u32, t: f32) -> f32 {
    let u = min(sqrt(max(t, 0.0)), 1.0);
    let x = u * f32(INV_SEGMENTS);
    let k = clamp(i32(x), 0, i32(INV_SEGMENTS) - 1);
    let fr = x - f32(k);
    let o = cd[ah + A_INV_OFF] + u32(k);
    let a = cf(o);
    let b = cf(o + 1u);
    return a + fr * (b - a);
}

fn gate_passed(g: u32, p0: vec3<f32>, p1: vec3<f32>) -> bool {
    let c = cv3(g + G_C);
    let n = cv3(g + G_N);
    let s0 = dot3(n, p0 - c);
    let s1 = dot3(n, p1 - c);
    if (!(s0 < 0.0 && s1 >= 0.0)) {
        return false;
    }
    let lam = s0 / (s0 - s1);
    let x = vec3<f32>(
        p0.x + lam * (p1.x - p0.x),
        p0.y + lam * (p1.y - p0.y),
        p0.z + lam * (p1.z - p0.z)
    );
    let rel = x - c;
    return abs(dot3(rel, cv3(g + G_EY))) <= cf(g + G_HW) && abs(dot3(rel, cv3(g + G_EZ))) <= cf(g + G_HH);
}

@compute @workgroup_size(256)
fn env_step(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = env_index(gid, nw);
    if (i >= TOTAL) {
        return;
    }
    let a = i / N;
    let e = i - a * N;
    let ah = AGENT_BASE + a * AGENT_STRIDE;
    let clock = atomicLoad(&ep[0]);

    // ---- physics (PhysSlices::lane) ----
    let araw = act[i];
    let a0 = fmin_nan(fmax_nan(araw.x, 0.0), 1.0);
    let a1 = fmin_nan(fmax_nan(araw.y, -1.0), 1.0);
    let a2 = fmin_nan(fmax_nan(araw.z, -1.0), 1.0);
    let a3 = fmin_nan(fmax_nan(araw.w, -1.0), 1.0);
    var mass_inv: f32;
    var acc_max: f32;
    var inertia: vec3<f32>;
    var inertia_inv: vec3<f32>;
    var alpha: f32;
    var tscale: f32;
    if (DR_ON) {
        mass_inv = drp[D_MINV * TOTAL + i];
        acc_max = drp[D_ACC * TOTAL + i];
        inertia = vec3<f32>(drp[D_I * TOTAL + i], drp[(D_I + 1u) * TOTAL + i], drp[(D_I + 2u) * TOTAL + i]);
        inertia_inv = vec3<f32>(drp[D_J * TOTAL + i], drp[(D_J + 1u) * TOTAL + i], drp[(D_J + 2u) * TOTAL + i]);
        alpha = drp[D_ALPHA * TOTAL + i];
        tscale = drp[D_TSCALE * TOTAL + i];
    } else {
        mass_inv = cf(ah + A_NOM);
        acc_max = cf(ah + A_NOM + 1u);
        inertia = cv3(ah + A_NOM + 2u);
        inertia_inv = cv3(ah + A_NOM + 5u);
        alpha = cf(ah + A_NOM + 8u);
        tscale = cf(ah + A_NOM + 9u);
    }
    var phi = ld(S_PHI, i);
    var theta = ld(S_THETA, i);
    var psi = ld(S_PSI, i);
    let tf_ = sin_cos(phi);
    let tt_ = sin_cos(theta);
    let tp_ = sin_cos(psi);
    let sf = tf_.x;
    let cf_ = tf_.y;
    let s_t = tt_.x;
    let c_t = tt_.y;
    let s_p = tp_.x;
    let c_p = tp_.y;
    var vx = ld(S_VX, i);
    var vy = ld(S_VY, i);
    var vz = ld(S_VZ, i);
    let p = ld(S_WP, i);
    let q = ld(S_WQ, i);
    let r = ld(S_WR, i);
    // body z axis (third column of R)
    let r13 = c_p * s_t * cf_ + s_p * sf;
    let r23 = s_p * s_t * cf_ - c_p * sf;
    let r33 = c_t * cf_;
    var acc: f32;
    var tau0: f32;
    var tau1: f32;
    var tau2: f32;
    if (BEM) {
        // motor_step
        let u0 = a0 * cf(ah + A_TMT);
        let u1 = a1 * cf(ah + A_TXY);
        let u2 = a2 * cf(ah + A_TXY);
        let u3 = a3 * cf(ah + A_TZ);
        let fmx = cf(ah + A_FMAX);
        let ifm = cf(ah + A_INVFMAX);
        var m: array<f32, 4>;
        for (var k = 0u; k < 4u; k++) {
            let al = ah + A_ALLOC + 4u * k;
            let f = min(max(cf(al) * u0 + cf(al + 1u) * u1 + cf(al + 2u) * u2 + cf(al + 3u) * u3, 0.0), fmx);
            let w_cmd = inverse_lookup(ah, f * ifm);
            let mk = ld(S_M0 + k, i);
            m[k] = mk + alpha * (w_cmd - mk);
            sv(S_M0 + k, i, m[k]);
        }
        // rotor_forces
        let tb = load_tab(ah);
        let vbz = r13 * vx + r23 * vy + r33 * vz;
        var fz = 0.0;
        tau0 = 0.0;
        tau1 = 0.0;
        tau2 = 0.0;
        for (var k = 0u; k < 4u; k++) {
            let x = cf(ah + A_XY + 2u * k);
            let y = cf(ah + A_XY + 2u * k + 1u);
            let v_ax = vbz + p * y - q * x;
            let tq = lookup(tb, v_ax, m[k]);
            let ti = tq.x * tscale;
            let qi = tq.y * tscale;
            fz = fz + ti;
            tau0 = tau0 + y * ti;
            tau1 = tau1 - x * ti;
            tau2 = tau2 + cf(ah + A_SPIN + k) * qi;
        }
        acc = fz * mass_inv;
    } else {
        // ideal_forces
        acc = a0 * acc_max * tscale;
        tau0 = a1 * cf(ah + A_TXY) * tscale;
        tau1 = a2 * cf(ah + A_TXY) * tscale;
        tau2 = a3 * cf(ah + A_TZ) * tscale;
    }
    let ox = ld(S_PX, i);
    let oy = ld(S_PY, i);
    let oz = ld(S_PZ, i);
    // integrate
    let dt = cf(T_DT);
    vx = vx + r13 * acc * dt;
    vy = vy + r23 * acc * dt;
    vz = vz + (r33 * acc - cf(ah + A_G)) * dt;
    let px = ox + vx * dt;
    let py = oy + vy * dt;
    let pz = oz + vz * dt;
    let ix = inertia.x;
    let iy = inertia.y;
    let iz = inertia.z;
    let p1u = p + (tau0 - (iz - iy) * q * r) * inertia_inv.x * dt;
    let q1u = q + (tau1 - (ix - iz) * r * p1u) * inertia_inv.y * dt;
    let r1u = r + (tau2 - (iy - ix) * p1u * q1u) * inertia_inv.z * dt;
    let p1 = min(max(p1u, -C_RATE_LIMIT), C_RATE_LIMIT);
    let q1 = min(max(q1u, -C_RATE_LIMIT), C_RATE_LIMIT);
    let r1 = min(max(r1u, -C_RATE_LIMIT), C_RATE_LIMIT);
    let ctg = max(c_t, C_CT_MIN);
    let tt = s_t / ctg;
    let dphi = p1 + sf * tt * q1 + cf_ * tt * r1;
    let dth = cf_ * q1 - sf * r1;
    let dpsi = (sf * q1 + cf_ * r1) / ctg;
    phi = wrap_pi(phi + dphi * dt);
    theta = min(max(theta + dth * dt, -C_THETA_LIMIT), C_THETA_LIMIT);
    psi = wrap_pi(psi + dpsi * dt);
    sv(S_PX, i, px);
    sv(S_PY, i, py);
    sv(S_PZ, i, pz);
    sv(S_VX, i, vx);
    sv(S_VY, i, vy);
    sv(S_VZ, i, vz);
    sv(S_PHI, i, phi);
    sv(S_THETA, i, theta);
    sv(S_PSI, i, psi);
    sv(S_WP, i, p1);
    sv(S_WQ, i, q1);
    sv(S_WR, i, r1);
    let tilt = sin_cos(theta).y * sin_cos(phi).y;

    // ---- reward::step_reward ----
    let level = ild(I_LEVEL, i);
    let lb = level_base(level);
    let l_thr = cf(lb + L_THRESHOLD);
    let l_wbase = cf(lb + L_WBASE);
    let l_alpha = cf(lb + L_ALPHA);
    let l_special = cf(lb + L_SPECIAL);
    let tg = vec3<f32>(ld(S_TGX, i), ld(S_TGY, i), ld(S_TGZ, i));
    let p0v = vec3<f32>(ox, oy, oz);
    let pv = vec3<f32>(px, py, pz);
    let vv = vec3<f32>(vx, vy, vz);
    let d0 = tg - p0v;
    let d_prev = sqrt(dot3(d0, d0));
    let dvec = tg - pv;
    let d_curr = sqrt(dot3(dvec, dvec));
    let inv = 1.0 / (d_curr + C_EPS);
    let dir = vec3<f32>(dvec.x * inv, dvec.y * inv, dvec.z * inv);
    let speed = sqrt(dot3(vv, vv));
    let hd = pz - cf(T_H_TARGET);
    let had = select(hd, -hd, hd < 0.0);
    let height = 0.2 * fexp(-2.0 * had);
    let alignment = 0.3 * dot3(vv, dir) / (sqrt(dot3(vv, vv)) + C_EPS);
    let smoothness = 0.5 * dot3(vv, dir) / (sqrt(dot3(vv, vv)) * sqrt(dot3(dir, dir)) + C_EPS);
    let xs = speed - cf(T_V_OPT);
    let speed_term = 0.3 * fexp(-0.5 * xs * xs);
    var rw = C_R_TIME + l_alpha * (d_prev - d_curr) + smoothness + speed_term + l_special * (height + alignment);

    // ---- flags (Chunk::rewards) ----
    let t = ild(I_T, i) + 1u;
    isv(I_T, i, t);
    let bmin = cv3(T_BMIN);
    let bmax = cv3(T_BMAX);
    let inside = px > bmin.x && px < bmax.x && py > bmin.y && py < bmax.y && pz > bmin.z && pz < bmax.z;
    let w2 = p1 * p1 + q1 * q1 + r1 * r1;
    let sane = inside && w2 <= cf(T_MAX_RATE2) && tilt >= cf(T_COS_TILT) && speed <= C_F32_MAX;
    let crashed = !sane;
    let timeout = t >= cd[T_TMAX];

    // ---- events ----
    let wpi = ild(I_WPI, i);
    var reached = false;
    if (KIND == KIND_HOVER) {
        if (d_curr < cf(T_HOLD_R) && speed < cf(T_HOLD_V)) {
            isv(I_HOLD, i, ild(I_HOLD, i) + 1u);
            rw += l_wbase / f32(cd[T_HOLD_STEPS]);
        } else {
            isv(I_HOLD, i, 0u);
        }
    } else if (KIND == KIND_GATES) {
        reached = gate_passed(cd[lb + L_GATES_OFF] + wpi * GATE_STRIDE, p0v, pv);
    } else {
        reached = d_curr < l_thr;
    }
    var success = false;
    if (reached) {
        var n = 1u;
        if (KIND != KIND_REACH) {
            n = cd[lb + L_NTARGETS];
        }
        let is_final = wpi + 1u >= n;
        let tf = f32(t);
        let tmax = f32(cd[T_TMAX]);
        var w_r = l_wbase;
        if (is_final) {
            w_r = 5.0 * l_wbase + cf(T_B_FINAL);
        }
        rw += w_r * clamp(1.0 - tf / tmax, 0.5, 1.0);
        if (is_final) {
            rw += (tmax - tf) * 0.2;
            success = true;
        } else {
            isv(I_WPI, i, wpi + 1u);
            let tn = cv3(cd[lb + L_TARGETS_OFF] + 3u * (wpi + 1u));
            sv(S_TGX, i, tn.x);
            sv(S_TGY, i, tn.y);
            sv(S_TGZ, i, tn.z);
        }
    }
    if (crashed) {
        rw -= cf(T_CRASH);
        success = false;
    }
    let terminated = crashed || success;
    let truncated = !terminated && timeout;
    if (truncated && KIND == KIND_HOVER) {
        success = ild(I_HOLD, i) >= cd[T_HOLD_STEPS];
    }
    let ret = ld(S_RET, i) + rw;
    sv(S_RET, i, ret);
    rew[i] = rw;
    flg[i] = select(0u, 1u, terminated) | select(0u, 2u, truncated) | select(0u, 4u, success)
        | select(0u, 8u, crashed);
    if (terminated || truncated) {
        write_obs_to(i, true);
        let slot = atomicAdd(&ep[1u + a], 1u);
        if (slot < CAP) {
            let b = EP_REC + (a * CAP + slot) * EP_WORDS;
            atomicStore(&ep[b], clock);
            atomicStore(&ep[b + 1u], e);
            atomicStore(&ep[b + 2u], bitcast<u32>(ret));
            atomicStore(&ep[b + 3u], t);
            atomicStore(&ep[b + 4u], select(0u, 1u, success) | select(0u, 2u, crashed));
            atomicStore(&ep[b + 5u], level);
        }
        reset_env(i, a, e);
    }
    write_obs_to(i, false);
}
