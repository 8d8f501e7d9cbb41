//! The GPU actor-critic, gradient clipping and Adam against the CPU learner (flyby_rl).

use flyby_gpu::testing::{GpuAdam, GpuNet, bench_forward_backward, read_params, upload_params};
use flyby_gpu::{AdapterChoice, Gpu};
use flyby_rl::ppo::{Adam, clip_grad_norm};
use flyby_rl::{ActorCritic, Arch, Workspace};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn gpu() -> Gpu {
    Gpu::new(&AdapterChoice::for_tests()).unwrap_or_else(|e| {
        panic!(
            "no GPU adapter for the flyby-gpu tests ({e}); install a Vulkan driver \
             (Mesa lavapipe: `apt-get install mesa-vulkan-drivers libvulkan1`) or set FLYBY_GPU_ADAPTER"
        )
    })
}

/// Standard normal (Box-Muller) times `s`.
fn normal(rng: &mut ChaCha8Rng, s: f32) -> f32 {
    let u: f64 = 1.0 - rng.random::<f64>();
    let v: f64 = rng.random::<f64>();
    ((-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32 * s
}

fn normal_vec(rng: &mut ChaCha8Rng, n: usize, s: f32) -> Vec<f32> {
    (0..n).map(|_| normal(rng, s)).collect()
}

/// max_i |got - want| / max(|want_i|, rms(want)).
fn rel_err(got: &[f32], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len());
    let rms = (want.iter().map(|w| w * w).sum::<f64>() / want.len().max(1) as f64).sqrt();
    got.iter()
        .zip(want)
        .map(|(&g, &w)| {
            let scale = w.abs().max(rms);
            if scale == 0.0 {
                (g as f64).abs()
            } else {
                (g as f64 - w).abs() / scale
            }
        })
        .fold(0.0, f64::max)
}

fn as64(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// A network with random biases and log_std (the init's are zero / constant).
fn agent_net(arch: Arch, seed: u64) -> ActorCritic<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut net = ActorCritic::<f32>::init(arch, &mut rng, -0.5);
    for l in 0..arch.layers {
        for p in &mut net.params[arch.b_off(l)..arch.b_off(l) + arch.hidden] {
            *p = rng.random_range(-0.3..0.3);
        }
    }
    let ho = arch.head_out();
    for p in &mut net.params[arch.head_b_off()..arch.head_b_off() + ho] {
        *p = rng.random_range(-0.3..0.3);
    }
    // a head with a visible policy part (the 0.01 gain makes it tiny)
    for p in &mut net.params[arch.head_w_off()..arch.head_b_off()] {
        *p += rng.random_range(-0.1..0.1);
    }
    net
}

/// Forward and backward of K agents on the GPU against ActorCritic<f32> and <f64>.
fn check_forward_backward(arch: Arch, agents: usize, rows: usize, tol: f64) {
    let gpu = gpu();
    let net = GpuNet::new(&gpu, arch, agents, rows).unwrap();
    let (od, ho, p) = (arch.obs_dim, arch.head_out(), arch.num_params());
    let cpu: Vec<ActorCritic<f32>> = (0..agents).map(|a| agent_net(arch, 100 + a as u64)).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let x = normal_vec(&mut rng, agents * rows * od, 1.5);
    let d_out = normal_vec(&mut rng, agents * rows * ho, 1.0 / rows as f32);
    let refs: Vec<&[f32]> = cpu.iter().map(|n| n.params.as_slice()).collect();
    let params = upload_params(&gpu, &arch, &refs).unwrap();
    let input = gpu.storage_init("x", &x, "").unwrap();
    let dout_b = gpu.storage_init("d_out", &d_out, "").unwrap();
    // sentinel in the grad buffer: log_std entries must survive, the rest be overwritten
    let grad = gpu.storage_init("grad", &vec![7.0f32; agents * p], "").unwrap();
    let b = net
        .bind(&gpu, &params, &input, Some(&dout_b), Some(&grad))
        .unwrap();
    let mut enc = gpu.encoder("t");
    net.encode_forward(&mut enc, &b);
    net.encode_backward(&mut enc, &b).unwrap();
    gpu.submit(enc).unwrap();
    let out = gpu.read::<f32>(net.out(), 0, agents * rows * ho).unwrap();
    let (mut worst_f, mut worst_g, mut cpu_f, mut cpu_g) = (0f64, 0f64, 0f64, 0f64);
    for a in 0..agents {
        let xa = &x[a * rows * od..(a + 1) * rows * od];
        let da = &d_out[a * rows * ho..(a + 1) * rows * ho];
        // f32 reference
        let mut ws = Workspace::<f32>::new(&arch, rows);
        cpu[a].forward(Some(xa), rows, &mut ws);
        ws.dout[..rows * ho].copy_from_slice(da);
        let mut g32 = vec![0f32; p];
        cpu[a].backward(Some(xa), rows, &mut ws, &mut g32);
        // f64 reference
        let n64 = cpu[a].cast::<f64>();
        let mut ws64 = Workspace::<f64>::new(&arch, rows);
        let x64 = as64(xa);
        n64.forward(Some(&x64), rows, &mut ws64);
        ws64.dout[..rows * ho].copy_from_slice(&as64(da));
        let mut g64 = vec![0f64; p];
        n64.backward(Some(&x64), rows, &mut ws64, &mut g64);

        let ga = read_params(&gpu, &arch, &grad, a).unwrap();
        let oa = &out[a * rows * ho..(a + 1) * rows * ho];
        // outputs: mean actions and values separately
        for c in 0..ho {
            let col = |v: &[f32]| -> Vec<f32> { (0..rows).map(|r| v[r * ho + c]).collect() };
            let want32 = as64(&col(&ws.out));
            let want64: Vec<f64> = (0..rows).map(|r| ws64.out[r * ho + c]).collect();
            let e32 = rel_err(&col(oa), &want32);
            let e64 = rel_err(&col(oa), &want64);
            assert!(
                e32 <= tol,
                "agent {a} output column {c}: relative error {e32:.2e} vs CPU f32"
            );
            worst_f = worst_f.max(e64);
            cpu_f = cpu_f.max(rel_err(&col(&ws.out), &want64));
        }
        for (name, off, shape) in arch.tensors() {
            let n: usize = shape.iter().product();
            if name == "log_std" {
                assert!(
                    ga[off..off + n].iter().all(|&g| g == 7.0),
                    "agent {a}: log_std gradient was touched"
                );
                continue;
            }
            let e32 = rel_err(&ga[off..off + n], &as64(&g32[off..off + n]));
            let e64 = rel_err(&ga[off..off + n], &g64[off..off + n]);
            assert!(
                e32 <= tol,
                "agent {a} gradient {name}: relative error {e32:.2e} vs CPU f32"
            );
            worst_g = worst_g.max(e64);
            cpu_g = cpu_g.max(rel_err(&g32[off..off + n], &g64[off..off + n]));
        }
    }
    println!(
        "{arch:?} K={agents} rows={rows} splits={}: max rel err vs f64: GPU out {worst_f:.2e} grad {worst_g:.2e}; \
         CPU f32 out {cpu_f:.2e} grad {cpu_g:.2e}",
        net.splits()
    );
    assert!(
        worst_f <= tol && worst_g <= tol,
        "GPU vs f64: out {worst_f:.2e} grad {worst_g:.2e}"
    );
}

#[test]
fn paper_net_matches_cpu() {
    check_forward_backward(Arch::paper(16, 4), 3, 100, 1e-4);
}

#[test]
fn paper_net_split_rows_matches_cpu() {
    // enough rows that the parameter gradients are split over several row chunks
    check_forward_backward(Arch::paper(16, 4), 2, 1500, 1e-4);
}

#[test]
fn odd_net_matches_cpu() {
    let arch = Arch {
        obs_dim: 7,
        act_dim: 3,
        hidden: 37,
        layers: 3,
    };
    check_forward_backward(arch, 3, 203, 1e-4);
    check_forward_backward(arch, 1, 1, 1e-4);
}

/// Several forwards and backwards with different inputs in one submission.
#[test]
fn many_passes_in_one_submission() {
    let gpu = gpu();
    let arch = Arch {
        obs_dim: 5,
        act_dim: 2,
        hidden: 24,
        layers: 2,
    };
    let (agents, rows) = (2, 50);
    let (od, ho, p) = (arch.obs_dim, arch.head_out(), arch.num_params());
    let net = GpuNet::new(&gpu, arch, agents, rows).unwrap();
    let cpu: Vec<ActorCritic<f32>> = (0..agents).map(|a| agent_net(arch, 5 + a as u64)).collect();
    let refs: Vec<&[f32]> = cpu.iter().map(|n| n.params.as_slice()).collect();
    let params = upload_params(&gpu, &arch, &refs).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let steps = 4;
    let xs: Vec<Vec<f32>> = (0..steps)
        .map(|_| normal_vec(&mut rng, agents * rows * od, 1.0))
        .collect();
    let ds: Vec<Vec<f32>> = (0..steps)
        .map(|_| normal_vec(&mut rng, agents * rows * ho, 0.1))
        .collect();
    let inputs: Vec<_> = xs.iter().map(|x| gpu.storage_init("x", x, "").unwrap()).collect();
    let douts: Vec<_> = ds.iter().map(|d| gpu.storage_init("d", d, "").unwrap()).collect();
    let grads: Vec<_> = (0..steps).map(|_| net.param_buffer(&gpu, "g").unwrap()).collect();
    let outs: Vec<_> = (0..steps)
        .map(|_| net.row_buffer(&gpu, "o", ho).unwrap())
        .collect();
    let binds: Vec<_> = (0..steps)
        .map(|s| {
            net.bind(&gpu, &params, &inputs[s], Some(&douts[s]), Some(&grads[s]))
                .unwrap()
        })
        .collect();
    let mut enc = gpu.encoder("t");
    for s in 0..steps {
        net.encode_forward(&mut enc, &binds[s]);
        enc.copy_buffer_to_buffer(net.out(), 0, &outs[s], 0, (agents * rows * ho * 4) as u64);
        net.encode_backward(&mut enc, &binds[s]).unwrap();
    }
    gpu.submit(enc).unwrap();
    for s in 0..steps {
        let out = gpu.read::<f32>(&outs[s], 0, agents * rows * ho).unwrap();
        for a in 0..agents {
            let xa = &xs[s][a * rows * od..(a + 1) * rows * od];
            let mut ws = Workspace::<f32>::new(&arch, rows);
            cpu[a].forward(Some(xa), rows, &mut ws);
            ws.dout[..rows * ho].copy_from_slice(&ds[s][a * rows * ho..(a + 1) * rows * ho]);
            let mut g = vec![0f32; p];
            cpu[a].backward(Some(xa), rows, &mut ws, &mut g);
            let e = rel_err(
                &out[a * rows * ho..(a + 1) * rows * ho],
                &as64(&ws.out[..rows * ho]),
            );
            assert!(e < 1e-4, "step {s} agent {a}: output error {e:.2e}");
            let ga = read_params(&gpu, &arch, &grads[s], a).unwrap();
            let pn = arch.log_std_off();
            let e = rel_err(&ga[..pn], &as64(&g[..pn]));
            assert!(e < 1e-4, "step {s} agent {a}: gradient error {e:.2e}");
        }
    }
}

#[test]
fn clip_grad_matches_cpu() {
    let gpu = gpu();
    let arch = Arch::paper(16, 4);
    let (agents, p) = (3, arch.num_params());
    let net = GpuNet::new(&gpu, arch, agents, 8).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    // norms about 0.3, 3 and 30 against max_norm 0.5
    let grads: Vec<Vec<f32>> = [0.3f32, 3.0, 30.0]
        .iter()
        .map(|s| normal_vec(&mut rng, p, s / (p as f32).sqrt()))
        .collect();
    let refs: Vec<&[f32]> = grads.iter().map(|g| g.as_slice()).collect();
    let buf = upload_params(&gpu, &arch, &refs).unwrap();
    let norm = gpu.storage("norm", 4 * agents as u64, "").unwrap();
    let cb = net.bind_clip(&gpu, &buf, &norm, 0.5).unwrap();
    let mut enc = gpu.encoder("clip");
    net.encode_clip_grad(&mut enc, &cb);
    gpu.submit(enc).unwrap();
    let norms = gpu.read::<f32>(&norm, 0, agents).unwrap();
    for a in 0..agents {
        let mut want = grads[a].clone();
        let n = clip_grad_norm(&mut want, 0.5);
        let got = read_params(&gpu, &arch, &buf, a).unwrap();
        let en = ((norms[a] as f64) - n).abs() / n;
        let eg = rel_err(&got, &as64(&want));
        println!(
            "clip agent {a}: norm {n:.4} (gpu {:.4}, rel err {en:.1e}), grad rel err {eg:.1e}",
            norms[a]
        );
        assert!(
            en < 1e-5 && eg < 1e-5,
            "agent {a}: norm error {en:.1e}, gradient error {eg:.1e}"
        );
    }
}

#[test]
fn adam_matches_cpu() {
    let gpu = gpu();
    let (agents, p) = (2, 3001);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let p0: Vec<Vec<f32>> = (0..agents).map(|_| normal_vec(&mut rng, p, 1.0)).collect();
    let mut all = p0.concat();
    let params = gpu.storage_init("params", &all, "").unwrap();
    let grad = gpu.storage("grad", (agents * p * 4) as u64, "").unwrap();
    let adam = GpuAdam::new(&gpu, agents, p, 1e-5).unwrap();
    let mut cpu: Vec<Adam> = (0..agents).map(|_| Adam::new(p, 1e-5)).collect();
    let mut lr = [3e-4f32, 1e-3];
    adam.set_lr(&gpu, &lr).unwrap();
    let b = adam.bind(&gpu, &params, &grad).unwrap();
    let steps = 300;
    for s in 0..steps {
        if s == 150 {
            lr = [1e-3, 2e-4];
            adam.set_lr(&gpu, &lr).unwrap();
        }
        // gradients pulling towards a per-step target, with noise
        let g: Vec<f32> = all.iter().map(|&x| 0.1 * x + normal(&mut rng, 0.05)).collect();
        gpu.write(&grad, 0, &g);
        let mut enc = gpu.encoder("adam");
        adam.encode_step(&mut enc, &b);
        gpu.submit(enc).unwrap();
        for a in 0..agents {
            cpu[a].step(&mut all[a * p..(a + 1) * p], &g[a * p..(a + 1) * p], lr[a] as f64);
        }
    }
    let got = gpu.read::<f32>(&params, 0, agents * p).unwrap();
    for a in 0..agents {
        let e = rel_err(&got[a * p..(a + 1) * p], &as64(&all[a * p..(a + 1) * p]));
        let st = adam.read_state(&gpu, a).unwrap();
        let em = rel_err(&st.m, &as64(&cpu[a].m));
        let ev = rel_err(&st.v, &as64(&cpu[a].v));
        println!("adam agent {a}, {steps} steps: params rel err {e:.2e}, m {em:.2e}, v {ev:.2e}");
        assert_eq!(st.t, steps as u64);
        assert!(
            e < 1e-4 && em < 1e-4 && ev < 1e-4,
            "agent {a}: params {e:.2e} m {em:.2e} v {ev:.2e}"
        );
    }
}

/// State written back continues exactly as the CPU optimiser (large step counts included).
#[test]
fn adam_state_round_trip() {
    let gpu = gpu();
    let (agents, p) = (3, 257);
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let adam = GpuAdam::new(&gpu, agents, p, 1e-8).unwrap();
    let mut all = normal_vec(&mut rng, agents * p, 1.0);
    let params = gpu.storage_init("params", &all, "").unwrap();
    let grad = gpu.storage("grad", (agents * p * 4) as u64, "").unwrap();
    let mut cpu: Vec<Adam> = Vec::new();
    for (a, t) in [(0usize, 0u64), (1, 1000), (2, 100_000)] {
        let mut s = Adam::new(p, 1e-8);
        s.m = normal_vec(&mut rng, p, 0.01);
        s.v = normal_vec(&mut rng, p, 0.01).iter().map(|x| x * x).collect();
        s.t = t;
        adam.write_state(&gpu, a, &s).unwrap();
        let back = adam.read_state(&gpu, a).unwrap();
        assert_eq!(
            (back.m.as_slice(), back.v.as_slice(), back.t),
            (s.m.as_slice(), s.v.as_slice(), t)
        );
        cpu.push(s);
    }
    let lr = [1e-3f32; 3];
    adam.set_lr(&gpu, &lr).unwrap();
    let b = adam.bind(&gpu, &params, &grad).unwrap();
    for _ in 0..20 {
        let g = normal_vec(&mut rng, agents * p, 0.1);
        gpu.write(&grad, 0, &g);
        let mut enc = gpu.encoder("adam");
        adam.encode_step(&mut enc, &b);
        gpu.submit(enc).unwrap();
        for a in 0..agents {
            cpu[a].step(&mut all[a * p..(a + 1) * p], &g[a * p..(a + 1) * p], 1e-3);
        }
    }
    let got = gpu.read::<f32>(&params, 0, agents * p).unwrap();
    for a in 0..agents {
        let e = rel_err(&got[a * p..(a + 1) * p], &as64(&all[a * p..(a + 1) * p]));
        assert!(e < 1e-5, "agent {a} (t {}): params rel err {e:.2e}", cpu[a].t);
        assert_eq!(adam.read_state(&gpu, a).unwrap().t, cpu[a].t);
    }
}

#[test]
fn throughput_helper_runs() {
    let gpu = gpu();
    let (f, fb) = bench_forward_backward(&gpu, Arch::paper(16, 4), 2, 512, 2).unwrap();
    println!(
        "{}: paper net, 2 agents x 512 rows: forward {f:.0} rows/s, forward+backward {fb:.0} rows/s",
        gpu.info()
    );
    assert!(f > 0.0 && fb > 0.0);
}

/// Large runs for the benchmark table (`cargo test -p flyby-gpu --release --test net -- --ignored --nocapture`).
#[test]
#[ignore]
fn throughput_table() {
    let gpu = gpu();
    let arch = Arch::paper(16, 4);
    let sizes: Vec<(usize, usize)> = std::env::var("FLYBY_NET_BENCH")
        .ok()
        .map(|s| {
            s.split(',')
                .filter_map(|p| {
                    let (k, r) = p.split_once('x')?;
                    Some((k.trim().parse().ok()?, r.trim().parse().ok()?))
                })
                .collect()
        })
        .unwrap_or_else(|| vec![(1, 4096), (4, 4096), (32, 2048), (32, 16384)]);
    for (k, r) in sizes {
        let (f, fb) = bench_forward_backward(&gpu, arch, k, r, 5).unwrap();
        println!(
            "{}: K={k} rows={r}: forward {:.3} M rows/s, forward+backward {:.3} M rows/s",
            gpu.info(),
            f / 1e6,
            fb / 1e6
        );
    }
}
