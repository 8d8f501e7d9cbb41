// Shared by every PPO kernel (prepended to each): the per-dispatch record (a dynamic
// uniform, 256-byte stride), the per-agent constants and a workgroup sum.

struct Rec {
    k: u32,      // agents
    n: u32,      // envs per agent
    t_len: u32,  // rollout steps
    od: u32,     // observation width
    ad: u32,     // action width
    p: u32,      // parameters per agent
    lso: u32,    // log_std offset in an agent's parameters
    mb: u32,     // largest minibatch (rows per agent of the minibatch buffers)
    slot: u32,   // rollout step written by this dispatch
    lo: u32,     // minibatch start in the permutation
    count: u32,  // minibatch rows (<= mb)
    epoch: u32,
    seq: u32,    // update sequence number (epoch * minibatches + m): stats row
    bsz: u32,    // samples per agent (t_len * n)
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(0) var<uniform> rec: Rec;

// Per-agent constants: CFG f32 words per agent (u32 fields bitcast).
const CFG: u32 = 16u;
const C_GAMMA: u32 = 0u;
const C_LAMBDA: u32 = 1u;
const C_CLIP: u32 = 2u;
const C_VF: u32 = 3u;
const C_ENT: u32 = 4u;
const C_OBS_CLIP: u32 = 5u;
const C_NORM_OBS: u32 = 6u;
const C_NORM_REW: u32 = 7u;
const C_SEED_LO: u32 = 8u;
const C_SEED_HI: u32 = 9u;
const C_CLIP_LO: u32 = 10u;
const C_CLIP_HI: u32 = 11u;
const C_ONE: u32 = 12u; // 1.0 (an opaque one, see ppo_obs_update)

const HALF_LN_2PI: f32 = 0.9189385332046728;

fn flat_id(gid: vec3<u32>, nw: vec3<u32>) -> u32 {
    return gid.x + gid.y * nw.x * 256u;
}
