//! Lookup table against the full solver, and its file format.

use flyby_rotor::{ParametricBlade, Rotor, RotorTable, TableSpec};

fn small_spec(rotor: &Rotor) -> TableSpec {
    TableSpec {
        omega_cells: 32,
        ..TableSpec::for_rotor(rotor)
    }
}

#[test]
fn default_table_matches_the_solver_off_grid() {
    let rotor = Rotor::apc_10x4_7();
    let table = RotorTable::build(&rotor, &TableSpec::for_rotor(&rotor)).unwrap();
    // Climb and hover: the BEM solution is continuous there, so the
    // discontinuity scan finds nothing and the target holds outright.
    let climb = table.check_accuracy_in(&rotor, 600, 7, (0.0, 30.0)).unwrap();
    assert!(climb.counted > 200);
    assert_eq!(climb.jump_points, 0, "{climb:?}");
    assert_eq!(climb.thrust_max_rel_err, climb.thrust_max_rel_err_smooth);
    assert!(climb.thrust_max_rel_err <= 0.01, "{climb:?}");
    assert!(climb.torque_max_rel_err <= 0.01, "{climb:?}");
    assert!(climb.thrust_r2 >= 0.999 && climb.torque_r2 >= 0.999, "{climb:?}");
    // Whole grid, descent included. Every point with an error above the scan
    // level lies in a cell where the exact solution itself is discontinuous
    // (bisected to a jump, not a steep slope); everywhere else the table meets
    // the 1 % target. Those cells are rare and all in descent.
    let all = table.check_accuracy(&rotor, 1500, 8).unwrap();
    assert!(
        all.thrust_max_rel_err_smooth <= 0.01 && all.torque_max_rel_err_smooth <= 0.01,
        "{all:?}"
    );
    assert!(all.jump_points * 50 <= all.points, "{all:?}");
    if let Some(v) = all.jump_v_max {
        assert!(v < 0.0, "{all:?}");
        assert!(all.max_solver_jump_rel >= 1e-3, "{all:?}");
    }
    assert!(
        all.thrust_mean_rel_err <= 0.005 && all.torque_mean_rel_err <= 0.005,
        "{all:?}"
    );
    assert!(all.thrust_r2 >= 0.999 && all.torque_r2 >= 0.999, "{all:?}");
}

#[test]
fn the_worst_descent_error_sits_on_a_real_jump_of_the_solution() {
    // Independent of the table's own scan: sample the exact solution densely
    // along V through the worst point's cell and find the step.
    let rotor = Rotor::apc_10x4_7();
    let spec = TableSpec::for_rotor(&rotor);
    let table = RotorTable::build(&rotor, &spec).unwrap();
    let rep = table.check_accuracy_in(&rotor, 1500, 8, (-10.0, -2.0)).unwrap();
    if rep.thrust_max_rel_err <= 0.01 {
        return; // nothing to explain
    }
    let vs = spec.v_nodes().unwrap();
    let i = vs.partition_point(|&x| x <= rep.worst_v).clamp(1, vs.len() - 1);
    let dw = spec.omega_max / spec.omega_cells as f64;
    let j = (rep.worst_omega / dw) as usize;
    let mut biggest = 0.0f64;
    for w in [rep.worst_omega, j as f64 * dw, (j + 1) as f64 * dw] {
        let n = 4000;
        let t: Vec<f64> = (0..=n)
            .map(|k| {
                let v = vs[i - 1] + (vs[i] - vs[i - 1]) * k as f64 / n as f64;
                rotor.solve(v, w, spec.rho).unwrap().thrust_n
            })
            .collect();
        let steps: Vec<f64> = t.windows(2).map(|p| (p[1] - p[0]).abs()).collect();
        let mut sorted = steps.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[n / 2];
        let max = sorted[n - 1];
        // A jump: one step of 1/4000 of the cell far larger than the typical one.
        if max > 100.0 * median {
            biggest = biggest.max(max / t[0].abs());
        }
    }
    assert!(biggest >= 2e-3, "no jump found near the worst point {rep:?}");
}

#[test]
fn zero_inflow_row_is_exact_and_lookup_clamps() {
    let rotor = Rotor::apc_10x4_7();
    let spec = small_spec(&rotor);
    let table = RotorTable::build(&rotor, &spec).unwrap();
    let vs = spec.v_nodes().unwrap();
    let zero = vs.iter().position(|&v| v == 0.0).expect("V = 0 is a node");
    for (j, &w) in spec.omega_nodes().iter().enumerate().step_by(5) {
        let exact = rotor.solve(0.0, w, spec.rho).unwrap();
        let node = table.node(zero, j).unwrap();
        assert_eq!(node, [exact.thrust_n as f32, exact.torque_nm as f32], "node {j}");
        let (t, q) = table.lookup(0.0, w as f32);
        assert!(
            (t - node[0]).abs() <= 1e-4 * node[0].abs().max(1e-3),
            "node {j}: {t} vs {}",
            node[0]
        );
        assert!(
            (q - node[1]).abs() <= 1e-4 * node[1].abs().max(1e-5),
            "node {j}: {q} vs {}",
            node[1]
        );
    }
    let (vmin, vmax) = table.v_range();
    assert_eq!(table.lookup(vmin - 50.0, 300.0), table.lookup(vmin, 300.0));
    assert_eq!(table.lookup(vmax + 50.0, 300.0), table.lookup(vmax, 300.0));
    let top = table.omega_max();
    assert_eq!(table.lookup(1.0, top * 2.0), table.lookup(1.0, top));
    assert_eq!(table.lookup(1.0, -5.0), table.lookup(1.0, 0.0));
    // Hover row is steepest near V = 0: the fine segment resolves it.
    let (t0, _) = table.lookup(0.0, 1000.0);
    let (t1, _) = table.lookup(0.5, 1000.0);
    assert!(t1 < t0);
}

#[test]
fn save_load_roundtrip_and_rejections() {
    let rotor = Rotor::apc_10x4_7();
    let table = RotorTable::build(&rotor, &small_spec(&rotor)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.json");
    table.save(&path).unwrap();
    let back = RotorTable::load(&path, Some(&rotor)).unwrap();
    for (v, w) in [(-3.3f32, 123.0f32), (0.0, 900.0), (12.7, 1500.0)] {
        assert_eq!(back.lookup(v, w), table.lookup(v, w));
    }
    // Another rotor: hash mismatch.
    let other = Rotor::parametric(&ParametricBlade {
        blades: 3,
        ..ParametricBlade::default()
    })
    .unwrap();
    let e = RotorTable::load(&path, Some(&other)).unwrap_err().to_string();
    assert!(e.contains("geometry hash") && e.contains("t.json"), "{e}");
    // Wrong version (the u32 after the 8 magic bytes).
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[8..12].copy_from_slice(&3u32.to_le_bytes());
    let bad = dir.path().join("v3.table");
    std::fs::write(&bad, &bytes).unwrap();
    let e = RotorTable::load(&bad, None).unwrap_err().to_string();
    assert!(e.contains("version 3") && e.contains("v3.table"), "{e}");
    // A version-1 JSON file (the earlier format, written here by hand) is still read.
    let json = serde_json::json!({
        "format": "flyby-rotor-table",
        "version": 1,
        "geometry_hash": table.geometry_hash(),
        "spec": table.spec(),
        "thrust_n": (0..table.spec().v_nodes().unwrap().len())
            .flat_map(|i| (0..=table.spec().omega_cells).map(move |j| (i, j)))
            .map(|(i, j)| table.node(i, j).unwrap()[0])
            .collect::<Vec<_>>(),
        "torque_nm": (0..table.spec().v_nodes().unwrap().len())
            .flat_map(|i| (0..=table.spec().omega_cells).map(move |j| (i, j)))
            .map(|(i, j)| table.node(i, j).unwrap()[1])
            .collect::<Vec<_>>(),
    });
    let v1 = dir.path().join("v1.json");
    std::fs::write(&v1, serde_json::to_vec(&json).unwrap()).unwrap();
    let old = RotorTable::load(&v1, Some(&rotor)).unwrap();
    assert_eq!(old.geometry_hash(), table.geometry_hash());
    assert_eq!(old.lookup(0.0, 900.0), table.lookup(0.0, 900.0));
    // Not a table.
    let junk = dir.path().join("junk.json");
    std::fs::write(&junk, "{\"format\":\"x\"}").unwrap();
    assert!(RotorTable::load(&junk, None).is_err());
    // Missing file.
    let e = RotorTable::load(&dir.path().join("none.json"), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("none.json"), "{e}");
    // Saving into a missing directory fails and leaves nothing.
    assert!(table.save(&dir.path().join("no/such/dir/t.json")).is_err());
}

/// Every stored value of a table, for bit comparisons.
fn nodes(t: &RotorTable) -> Vec<[u32; 2]> {
    let n_v = t.spec().v_nodes().unwrap().len();
    (0..n_v)
        .flat_map(|i| (0..=t.spec().omega_cells).map(move |j| (i, j)))
        .map(|(i, j)| t.node(i, j).unwrap().map(f32::to_bits))
        .collect()
}

#[test]
fn bytes_round_trip_bit_exact_and_refuse_corruption_and_other_rotors() {
    let rotor = Rotor::apc_10x4_7();
    let table = RotorTable::build(&rotor, &small_spec(&rotor)).unwrap();
    let bytes = table.to_bytes();
    // a pure function of the table
    assert_eq!(bytes, table.to_bytes());
    let back = RotorTable::from_bytes(&bytes, Some(&rotor)).unwrap();
    assert_eq!(nodes(&back), nodes(&table));
    assert_eq!(back.spec(), table.spec());
    assert_eq!(back.geometry_hash(), rotor.geometry_hash());
    assert_eq!(back.content_hash(), table.content_hash());
    assert_eq!(back.to_bytes(), bytes);
    // save writes the same bytes
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.table");
    table.save(&path).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), bytes);
    // the content hash changes with the numbers: a second table of another rotor differs
    let other = Rotor::parametric(&ParametricBlade {
        pitch_delta_deg: 2.0,
        ..ParametricBlade::default()
    })
    .unwrap();
    let t2 = RotorTable::build(&other, &small_spec(&other)).unwrap();
    assert_ne!(t2.content_hash(), table.content_hash());
    // wrong rotor
    let e = RotorTable::from_bytes(&bytes, Some(&other))
        .unwrap_err()
        .to_string();
    assert!(e.contains("geometry hash") && e.contains("another rotor"), "{e}");
    // one flipped bit anywhere in the data is refused by the content hash
    for k in [bytes.len() - 1, bytes.len() - 8 * 500 - 3, bytes.len() / 2 + 17] {
        let mut bad = bytes.clone();
        bad[k] ^= 0x10;
        let e = RotorTable::from_bytes(&bad, None).unwrap_err().to_string();
        assert!(
            e.contains("content hash") && e.contains("corrupted"),
            "byte {k}: {e}"
        );
    }
    // truncated, extended, empty, foreign
    let e = RotorTable::from_bytes(&bytes[..bytes.len() - 4], None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("truncated"), "{e}");
    let mut longer = bytes.clone();
    longer.extend_from_slice(&[0; 8]);
    assert!(RotorTable::from_bytes(&longer, None).is_err());
    assert!(RotorTable::from_bytes(&[], None).is_err());
    let e = RotorTable::from_bytes(b"PNG\x89 not a table at all", None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("not a rotor table"), "{e}");
    // a header edited to claim another geometry is refused by the content hash
    let h_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[16..16 + h_len]).unwrap();
    let forged_header = header.replace(rotor.geometry_hash(), other.geometry_hash());
    let mut forged = bytes[..12].to_vec();
    forged.extend_from_slice(&(forged_header.len() as u32).to_le_bytes());
    forged.extend_from_slice(forged_header.as_bytes());
    forged.extend_from_slice(&bytes[16 + h_len..]);
    let e = RotorTable::from_bytes(&forged, Some(&other))
        .unwrap_err()
        .to_string();
    assert!(e.contains("content hash"), "{e}");
}

#[test]
fn bad_specs_are_rejected() {
    let rotor = Rotor::apc_10x4_7();
    let good = TableSpec::for_rotor(&rotor);
    let bad = [
        TableSpec {
            dv_fine: 0.3,
            ..good.clone()
        }, // V = 0 not a node
        TableSpec {
            v_fine_lo: 0.5,
            ..good.clone()
        }, // fine segment must straddle 0
        TableSpec {
            omega_cells: 1,
            ..good.clone()
        },
        TableSpec {
            omega_max: f64::NAN,
            ..good.clone()
        },
        TableSpec {
            dv_coarse: 0.05,
            ..good.clone()
        }, // coarse finer than fine
    ];
    for s in bad {
        assert!(RotorTable::build(&rotor, &s).is_err(), "{s:?}");
    }
}

#[test]
fn build_does_not_depend_on_the_thread_count() {
    let rotor = Rotor::apc_10x4_7();
    let spec = TableSpec {
        omega_cells: 8,
        ..TableSpec::for_rotor(&rotor)
    };
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let a = one.install(|| RotorTable::build(&rotor, &spec).unwrap());
    let b = RotorTable::build(&rotor, &spec).unwrap();
    let n_v = spec.v_nodes().unwrap().len();
    for i in 0..n_v {
        for j in 0..=spec.omega_cells {
            assert_eq!(a.node(i, j), b.node(i, j));
        }
    }
    assert!(a.node(n_v, 0).is_none());
}

/// The table's nodes as a version-1 JSON file, with `edit` applied to the (thrust, torque)
/// pairs: what anyone can write, since that form carries no content hash.
fn edited_json(table: &RotorTable, edit: impl Fn(usize, &mut [f32; 2])) -> Vec<u8> {
    let n_v = table.spec().v_nodes().unwrap().len();
    let n_w = table.spec().omega_cells + 1;
    let (mut thrust, mut torque) = (Vec::new(), Vec::new());
    for i in 0..n_v {
        for j in 0..n_w {
            let mut node = table.node(i, j).unwrap();
            edit(i * n_w + j, &mut node);
            thrust.push(node[0]);
            torque.push(node[1]);
        }
    }
    serde_json::to_vec(&serde_json::json!({
        "format": flyby_rotor::TABLE_FORMAT, "version": 1, "geometry_hash": table.geometry_hash(),
        "spec": table.spec(), "thrust_n": thrust, "torque_nm": torque,
    }))
    .unwrap()
}

#[test]
fn verifying_nodes_accepts_the_solves_and_refuses_an_inflated_table() {
    let rotor = Rotor::apc_10x4_7();
    let table = RotorTable::build(&rotor, &small_spec(&rotor)).unwrap();
    table.verify_nodes(&rotor, 200, 1).unwrap();
    // The same numbers read back from the unhashed form still verify.
    let same = RotorTable::from_bytes(&edited_json(&table, |_, _| {}), Some(&rotor)).unwrap();
    same.verify_nodes(&rotor, 200, 2).unwrap();
    // Thrust scaled by 5 % everywhere: any sampled node shows it.
    let scaled = RotorTable::from_bytes(&edited_json(&table, |_, n| n[0] *= 1.05), Some(&rotor)).unwrap();
    let e = scaled.verify_nodes(&rotor, 1, 3).unwrap_err().to_string();
    assert!(e.contains("thrust") && e.contains("the BEM solve gives"), "{e}");
    // One node raised to the table's largest thrust and beyond: checked even with no samples.
    let peak = table.max_abs_thrust();
    let spike = RotorTable::from_bytes(
        &edited_json(&table, |k, n| {
            if k == 5 {
                n[0] = 2.0 * peak;
            }
        }),
        Some(&rotor),
    )
    .unwrap();
    assert!(spike.verify_nodes(&rotor, 0, 4).is_err());
    // Another rotor's table is refused on its geometry.
    let other = Rotor::parametric(&ParametricBlade {
        pitch_delta_deg: 3.0,
        ..ParametricBlade::default()
    })
    .unwrap();
    let e = table.verify_nodes(&other, 10, 5).unwrap_err().to_string();
    assert!(e.contains("another rotor"), "{e}");
}
