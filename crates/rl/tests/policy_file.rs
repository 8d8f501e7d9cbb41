//! Policy files: round trip to bit-identical actions, and clear errors for
//! corrupt files and mismatched observation sizes.

use flyby_rl::{PointMass, Policy, RlError, TrainConfig, Trainer, VecEnv, evaluate};

fn trained(normalize: bool) -> Policy {
    let cfg = TrainConfig {
        num_envs: 16,
        rollout_steps: 32,
        total_steps: 16 * 32 * 3,
        hidden: 32,
        layers: 2,
        normalize_obs: normalize,
        ..TrainConfig::default()
    };
    let mut t = Trainer::new(PointMass::new(16, 4), cfg, 4).unwrap();
    t.run(|_| {}).unwrap();
    Policy::from_trainer(&t, "point-mass (test)", "reach-origin")
}

#[test]
fn round_trip_gives_bit_identical_actions() {
    let dir = tempfile::tempdir().unwrap();
    for normalize in [false, true] {
        let p = trained(normalize);
        let path = dir.path().join(format!("p{normalize}.safetensors"));
        p.save(&path).unwrap();
        let q = Policy::load(&path).unwrap();
        assert_eq!(p, q);
        // the file is a pure function of the policy: saving again gives the same bytes
        assert_eq!(std::fs::read(&path).unwrap(), q.to_bytes().unwrap());
        assert_eq!(q.info.task, "reach-origin");
        assert_eq!(q.info.train_config.as_ref().unwrap().hidden, 32);
        assert!(q.info.code_version.starts_with("flyby-rl "));
        let env = PointMass::new(50, 77);
        let mut obs = vec![0.0; 50 * 6];
        env.observe(&mut obs);
        let (mut a1, mut a2) = (vec![0.0; 150], vec![0.0; 150]);
        p.act_mean(&obs, 50, &mut p.workspace(50), &mut a1);
        q.act_mean(&obs, 50, &mut q.workspace(50), &mut a2);
        assert_eq!(
            a1.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            a2.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        let r1 = evaluate(&p, &mut PointMass::new(20, 5), 10_000).unwrap();
        let r2 = evaluate(&q, &mut PointMass::new(20, 5), 10_000).unwrap();
        assert_eq!(r1, r2);
        assert_eq!(r1.episodes, 20);
        assert!((r1.mean_length - 100.0).abs() < 1e-9 || r1.mean_length < 100.0);
    }
}

#[test]
fn corrupt_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = trained(true);
    let bytes = p.to_bytes().unwrap();
    // a flipped byte in the tensor data (the end of the file)
    let mut flipped = bytes.clone();
    let k = flipped.len() - 7;
    flipped[k] ^= 0x40;
    let e = Policy::from_bytes(&flipped, std::path::Path::new("x.safetensors")).unwrap_err();
    assert!(
        e.to_string().contains("x.safetensors") && e.to_string().contains("SHA-256"),
        "{e}"
    );
    // truncated
    let e = Policy::from_bytes(&bytes[..bytes.len() / 2], std::path::Path::new("t.safetensors")).unwrap_err();
    assert!(matches!(e, RlError::PolicyFormat { .. }), "{e}");
    // garbage and empty
    for junk in [&b"hello world, not a policy"[..], &[][..]] {
        assert!(matches!(
            Policy::from_bytes(junk, std::path::Path::new("j")),
            Err(RlError::PolicyFormat { .. })
        ));
    }
    // missing file
    let e = Policy::load(&dir.path().join("none.safetensors")).unwrap_err();
    assert!(e.to_string().contains("none.safetensors"), "{e}");
}

#[test]
fn wrong_observation_size_is_a_clear_error() {
    let p = trained(false);
    let e = p
        .check_dims(16, 4, std::path::Path::new("pm.safetensors"))
        .unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("observation size is 6") && msg.contains("needs 16"),
        "{msg}"
    );
}
