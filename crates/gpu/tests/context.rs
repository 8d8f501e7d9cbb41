//! The device layer on whatever adapter the machine has (CI: Mesa lavapipe). No adapter at
//! all fails these tests: the GPU backend is never "tested" by being skipped.

use flyby_gpu::testing::Binding;
use flyby_gpu::{AdapterChoice, Gpu, GpuError};

fn gpu() -> Gpu {
    Gpu::new(&AdapterChoice::for_tests()).unwrap_or_else(|e| {
        panic!("the GPU tests need a Vulkan adapter (CI installs mesa-vulkan-drivers): {e}")
    })
}

const SQUARE: &str = r#"
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read_write> y: array<f32>;
@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = gid.x + gid.y * nw.x * 256u;
    if (i < arrayLength(&x)) { y[i] = x[i] * x[i] + 1.0; }
}
"#;

#[test]
fn a_kernel_runs_and_reads_back() {
    let g = gpu();
    eprintln!("adapter: {}", g.info());
    let n = 1000usize;
    let x: Vec<f32> = (0..n).map(|i| i as f32 * 0.5).collect();
    let xb = g.storage_init("x", &x, "").unwrap();
    let yb = g.storage("y", (n * 4) as u64, "").unwrap();
    let k = g
        .kernel("square", SQUARE, "main", &[Binding::Read, Binding::ReadWrite])
        .unwrap();
    let bg = g.bind(&k, &[&xb, &yb]).unwrap();
    let mut enc = g.encoder("t");
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        pass.set_pipeline(&k.pipeline);
        pass.set_bind_group(0, &bg, &[]);
        let [gx, gy, gz] = g.groups_1d("square", n as u64).unwrap();
        pass.dispatch_workgroups(gx, gy, gz);
    }
    g.submit(enc).unwrap();
    let y: Vec<f32> = g.read(&yb, 0, n).unwrap();
    for i in 0..n {
        assert_eq!(y[i], x[i] * x[i] + 1.0);
    }
}

#[test]
fn bad_shaders_oversized_buffers_and_unknown_adapters_are_clear_errors() {
    let g = gpu();
    let Err(e) = g.kernel("broken", "fn main( {", "main", &[]) else {
        panic!("a broken shader is refused")
    };
    assert!(matches!(e, GpuError::Shader { .. }), "{e}");
    let too_big = g.max_binding() + 4;
    let Err(e) = g.storage("huge", too_big, "use fewer environments") else {
        panic!("an oversized buffer is refused")
    };
    let msg = e.to_string();
    assert!(
        msg.contains("huge") && msg.contains("max_") && msg.contains("fewer environments"),
        "{msg}"
    );
    let Err(e) = Gpu::new(&AdapterChoice::Named("no-such-adapter-xyz".into())) else {
        panic!("an unknown adapter is refused")
    };
    assert!(e.to_string().contains("no-such-adapter-xyz"), "{e}");
    g.set_fault("simulated loss");
    let Err(e) = g.wait() else {
        panic!("a lost device is an error")
    };
    assert!(
        matches!(e, GpuError::DeviceLost { .. }) && e.to_string().contains("simulated loss"),
        "{e}"
    );
}
