//! The ask/tell contract: exact resume from serialized state, order independence, seeding, and
//! rejection of bad input without damage to the state.

use flyby_evo::{EvalResult, EvoError, Nsga2, Nsga2Config, Outcome, Problem, Spec, Variable, problems};

fn zdt1() -> Box<dyn Problem> {
    problems::by_name("zdt1").unwrap()
}

fn small() -> Nsga2Config {
    Nsga2Config {
        population: 24,
        ..Default::default()
    }
}

fn evaluate(p: &dyn Problem, c: &flyby_evo::Candidate) -> EvalResult {
    let (f, g) = p.evaluate(&c.x);
    EvalResult::constrained(c.id, f, g)
}

/// Runs whole generations, asking everything and telling in order.
fn step(opt: &mut Nsga2, p: &dyn Problem, generations: u64) {
    let end = opt.generation() + generations;
    while opt.generation() < end {
        let mut cands = opt.pending();
        cands.extend(opt.ask(usize::MAX));
        opt.tell(cands.iter().map(|c| evaluate(p, c)).collect()).unwrap();
    }
}

fn json(opt: &Nsga2) -> String {
    serde_json::to_string(opt).unwrap()
}

#[test]
fn resume_from_json_is_bit_for_bit_identical() {
    let p = zdt1();
    let mut straight = Nsga2::new(p.spec(), small(), 42).unwrap();
    step(&mut straight, p.as_ref(), 30);

    let mut first = Nsga2::new(p.spec(), small(), 42).unwrap();
    step(&mut first, p.as_ref(), 12);
    // Interrupt in the middle of a batch too: some asked and told, some asked only.
    let asked = first.ask(10);
    first
        .tell(asked[..6].iter().map(|c| evaluate(p.as_ref(), c)).collect())
        .unwrap();
    let saved = json(&first);
    drop(first);
    let mut resumed: Nsga2 = serde_json::from_str(&saved).unwrap();
    assert_eq!(json(&resumed), saved, "serialization is a fixed point");
    let pending = resumed.pending();
    assert_eq!(
        pending.iter().map(|c| c.id).collect::<Vec<_>>(),
        asked[6..].iter().map(|c| c.id).collect::<Vec<_>>()
    );
    resumed
        .tell(pending.iter().map(|c| evaluate(p.as_ref(), c)).collect())
        .unwrap();
    let end = 30;
    while resumed.generation() < end {
        let res = resumed
            .ask(usize::MAX)
            .iter()
            .map(|c| evaluate(p.as_ref(), c))
            .collect();
        resumed.tell(res).unwrap();
    }
    assert_eq!(resumed, straight);
    assert_eq!(json(&resumed), json(&straight));
    for (a, b) in resumed.population().iter().zip(straight.population()) {
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.x), bits(&b.x));
    }
}

#[test]
fn results_in_any_order_and_grouping_give_the_same_study() {
    let p = zdt1();
    let mut in_order = Nsga2::new(p.spec(), small(), 5).unwrap();
    step(&mut in_order, p.as_ref(), 8);

    let mut shuffled = Nsga2::new(p.spec(), small(), 5).unwrap();
    let mut k = 1usize;
    while shuffled.generation() < 8 {
        // Ask in uneven chunks, tell in reverse and interleaved groups.
        let mut cands = Vec::new();
        loop {
            let got = shuffled.ask(k % 7 + 1);
            k += 1;
            if got.is_empty() {
                break;
            }
            cands.extend(got);
        }
        cands.reverse();
        let (odd, even): (Vec<_>, Vec<_>) = cands.iter().enumerate().partition(|(i, _)| i % 2 == 1);
        let told = shuffled
            .tell(odd.into_iter().map(|(_, c)| evaluate(p.as_ref(), c)).collect())
            .unwrap();
        assert!(!told.generation_completed);
        for (_, c) in even {
            shuffled.tell(vec![evaluate(p.as_ref(), c)]).unwrap();
        }
    }
    assert_eq!(json(&shuffled), json(&in_order));
}

#[test]
fn same_seed_same_sequence_other_seed_other_sequence() {
    let p = zdt1();
    let run = |seed| {
        let mut o = Nsga2::new(p.spec(), small(), seed).unwrap();
        step(&mut o, p.as_ref(), 5);
        o.ask(usize::MAX)
    };
    assert_eq!(run(3), run(3));
    assert_ne!(run(3), run(4));
}

/// A bad tell returns the named error and leaves the state exactly as it was; the study then
/// continues identically to one that never saw the bad input.
fn assert_rejected(
    bad: impl Fn(&[flyby_evo::Candidate]) -> Vec<EvalResult>,
    expect: impl Fn(&EvoError) -> bool,
) {
    let p = problems::by_name("bnh").unwrap();
    let mut clean = Nsga2::new(p.spec(), small(), 9).unwrap();
    let mut dirty = clean.clone();
    step(&mut clean, p.as_ref(), 2);
    step(&mut dirty, p.as_ref(), 2);
    let c1 = clean.ask(5);
    let c2 = dirty.ask(5);
    // One good result first, so a partially applied bad call would show.
    clean.tell(vec![evaluate(p.as_ref(), &c1[0])]).unwrap();
    dirty.tell(vec![evaluate(p.as_ref(), &c2[0])]).unwrap();
    let before = json(&dirty);
    let mut results = vec![evaluate(p.as_ref(), &c2[1])];
    results.extend(bad(&c2));
    let err = dirty.tell(results).unwrap_err();
    assert!(expect(&err), "unexpected error: {err}");
    assert!(!err.to_string().is_empty());
    assert_eq!(json(&dirty), before, "state changed by a rejected tell: {err}");
    step(&mut clean, p.as_ref(), 3);
    step(&mut dirty, p.as_ref(), 3);
    assert_eq!(json(&clean), json(&dirty));
}

#[test]
fn nan_objective_is_rejected() {
    assert_rejected(
        |c| {
            vec![EvalResult::constrained(
                c[2].id,
                vec![1.0, f64::NAN],
                vec![0.0, 0.0],
            )]
        },
        |e| matches!(e, EvoError::NonFiniteObjective { index: 1, .. }),
    );
}

#[test]
fn infinite_constraint_is_rejected() {
    assert_rejected(
        |c| {
            vec![EvalResult::constrained(
                c[2].id,
                vec![1.0, 2.0],
                vec![f64::INFINITY, 0.0],
            )]
        },
        |e| matches!(e, EvoError::NonFiniteConstraint { index: 0, .. }),
    );
}

#[test]
fn wrong_number_of_objectives_or_constraints_is_rejected() {
    assert_rejected(
        |c| {
            vec![EvalResult::constrained(
                c[2].id,
                vec![1.0, 2.0, 3.0],
                vec![0.0, 0.0],
            )]
        },
        |e| {
            matches!(
                e,
                EvoError::ObjectiveCount {
                    expected: 2,
                    got: 3,
                    ..
                }
            )
        },
    );
    assert_rejected(
        |c| vec![EvalResult::objectives(c[2].id, vec![1.0, 2.0])],
        |e| {
            matches!(
                e,
                EvoError::ConstraintCount {
                    expected: 2,
                    got: 0,
                    ..
                }
            )
        },
    );
}

#[test]
fn never_asked_or_repeated_ids_are_rejected() {
    // Not yet handed out (exists in the batch but ask did not return it).
    assert_rejected(
        |c| {
            vec![EvalResult::constrained(
                c[4].id + 1,
                vec![1.0, 2.0],
                vec![0.0, 0.0],
            )]
        },
        |e| matches!(e, EvoError::UnknownCandidate { .. }),
    );
    // From a finished generation, and from the future.
    assert_rejected(
        |_| vec![EvalResult::failed(0, "stale")],
        |e| matches!(e, EvoError::UnknownCandidate { id: 0 }),
    );
    assert_rejected(
        |_| vec![EvalResult::failed(1 << 40, "bogus")],
        |e| matches!(e, EvoError::UnknownCandidate { .. }),
    );
    // Already told (in an earlier call), and twice in one call.
    assert_rejected(
        |c| vec![EvalResult::failed(c[0].id, "again")],
        |e| matches!(e, EvoError::DuplicateResult { .. }),
    );
    assert_rejected(
        |c| vec![EvalResult::failed(c[3].id, "a"), EvalResult::failed(c[3].id, "b")],
        |e| matches!(e, EvoError::DuplicateResult { .. }),
    );
}

#[test]
fn bad_search_space_and_config_are_rejected() {
    let err = Nsga2::new(
        Spec::minimize(vec![Variable::continuous("arm_length", 0.3, 0.1)], 2),
        small(),
        1,
    )
    .unwrap_err();
    assert!(matches!(err, EvoError::InvertedBounds { index: 0, .. }));
    assert!(err.to_string().contains("arm_length") && err.to_string().contains("lower <= upper"));
    let err = Nsga2::new(
        Spec::minimize(vec![Variable::integer("blades", 5, 2)], 2),
        small(),
        1,
    )
    .unwrap_err();
    assert!(matches!(err, EvoError::InvertedBounds { .. }));
    let err = Nsga2::new(
        Spec::minimize(vec![Variable::continuous("r", 0.0, f64::NAN)], 2),
        small(),
        1,
    )
    .unwrap_err();
    assert!(matches!(err, EvoError::NonFiniteBound { .. }));
    // Finite bounds whose difference overflows would make sampling and mutation produce NaN genes.
    let err = Nsga2::new(
        Spec::minimize(vec![Variable::continuous("wide", -f64::MAX, f64::MAX)], 2),
        small(),
        1,
    )
    .unwrap_err();
    assert!(
        matches!(err, EvoError::BoundRangeTooWide { index: 0, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("wide") && err.to_string().contains("upper - lower"));
    // The widest accepted range still gives finite genes inside the bounds.
    let half = f64::MAX / 2.0;
    let mut opt = Nsga2::new(
        Spec::minimize(vec![Variable::continuous("w", -half, half)], 2),
        small(),
        3,
    )
    .unwrap();
    for round in 0..3 {
        let cands = opt.ask(small().population);
        for c in &cands {
            assert!(
                c.x[0].is_finite() && c.x[0].abs() <= half,
                "round {round}: {:?}",
                c.x
            );
        }
        let res = cands
            .iter()
            .map(|c| EvalResult::objectives(c.id, vec![c.x[0] / half, -c.x[0] / half]))
            .collect();
        opt.tell(res).unwrap();
    }
    assert!(matches!(
        Nsga2::new(Spec::minimize(vec![], 2), small(), 1),
        Err(EvoError::NoVariables)
    ));
    assert!(matches!(
        Nsga2::new(
            Spec::minimize(vec![Variable::continuous("x", 0.0, 1.0)], 0),
            small(),
            1
        ),
        Err(EvoError::NoObjectives)
    ));
    let cfg = Nsga2Config {
        crossover_prob: 1.5,
        ..small()
    };
    assert!(matches!(
        Nsga2::new(
            Spec::minimize(vec![Variable::continuous("x", 0.0, 1.0)], 2),
            cfg,
            1
        ),
        Err(EvoError::InvalidConfig {
            field: "crossover_prob",
            ..
        })
    ));
}

#[test]
fn corrupt_state_is_rejected_on_load() {
    let p = zdt1();
    let mut o = Nsga2::new(p.spec(), small(), 1).unwrap();
    step(&mut o, p.as_ref(), 2);
    let mut v: serde_json::Value = serde_json::to_value(&o).unwrap();
    v["population"][0]["x"][0] = serde_json::json!(7.5); // outside [0, 1]
    let err = serde_json::from_value::<Nsga2>(v.clone())
        .unwrap_err()
        .to_string();
    assert!(err.contains("outside its domain"), "{err}");
    v["population"][0]["x"][0] = serde_json::json!(0.5);
    v["format_version"] = serde_json::json!(99);
    assert!(serde_json::from_value::<Nsga2>(v).is_err());
}

#[test]
fn failures_are_kept_as_worst_infeasible_with_their_reason() {
    let p = zdt1();
    let mut o = Nsga2::new(p.spec(), small(), 11).unwrap();
    let mut n_failed = 0;
    while o.generation() < 15 {
        let res = o
            .ask(usize::MAX)
            .iter()
            .map(|c| {
                // Fail deterministically on a slice of the space.
                if c.x[1] > 0.8 {
                    n_failed += 1;
                    EvalResult::failed(c.id, format!("training diverged at x2 = {:.3}", c.x[1]))
                } else {
                    evaluate(p.as_ref(), c)
                }
            })
            .collect();
        o.tell(res).unwrap();
    }
    assert_eq!(o.failures(), n_failed);
    assert!(n_failed > 0);
    let pop = o.population();
    // Failed members only appear after every evaluated member, and carry their reason.
    if let Some(first_failed) = pop.iter().position(|i| i.failure.is_some()) {
        assert!(pop[first_failed..].iter().all(|i| i.failure.is_some()));
        assert!(pop[first_failed].failure.as_ref().unwrap().contains("diverged"));
    }
    assert!(
        o.front()
            .iter()
            .all(|i| i.failure.is_none() && i.objectives.is_some())
    );
    // A study of only failures still runs and keeps its population (ranked, never dropped).
    let mut all_fail = Nsga2::new(p.spec(), small(), 2).unwrap();
    while all_fail.generation() < 3 {
        let res = all_fail
            .ask(usize::MAX)
            .iter()
            .map(|c| EvalResult::failed(c.id, "worker lost"))
            .collect();
        all_fail.tell(res).unwrap();
    }
    assert_eq!(all_fail.population().len(), 24);
    assert!(all_fail.front().is_empty());
    assert!(matches!(&all_fail.population()[0].failure, Some(r) if r == "worker lost"));
    let _ = Outcome::Failed {
        reason: String::new(),
    };
}

#[test]
fn integers_stay_integral_and_the_mixed_optimum_is_found() {
    // f1 = (n - 3)^2 + x^2, f2 = (n - 3)^2 + (x - 2)^2: Pareto set n = 3, x in [0, 2].
    let spec = Spec::minimize(
        vec![
            Variable::integer("blades", 0, 10),
            Variable::continuous("x", -5.0, 5.0),
        ],
        2,
    );
    let mut o = Nsga2::new(
        spec,
        Nsga2Config {
            population: 40,
            ..Default::default()
        },
        3,
    )
    .unwrap();
    let mut seen = std::collections::BTreeSet::new();
    while o.generation() < 60 {
        let res = o
            .ask(usize::MAX)
            .iter()
            .map(|c| {
                let (n, x) = (c.x[0], c.x[1]);
                assert_eq!(n.fract(), 0.0);
                assert!((0.0..=10.0).contains(&n));
                seen.insert(n as i64);
                let d = (n - 3.0).powi(2);
                EvalResult::objectives(c.id, vec![d + x * x, d + (x - 2.0).powi(2)])
            })
            .collect();
        o.tell(res).unwrap();
    }
    assert_eq!(seen.len(), 11, "every integer value visited: {seen:?}");
    let front = o.front();
    assert!(front.len() >= 30);
    for i in &front {
        assert!(i.x[0] == 3.0 && (-0.05..=2.05).contains(&i.x[1]), "{:?}", i.x);
    }
}

#[test]
fn initial_designs_come_first_and_bad_ones_are_rejected() {
    let spec = Spec::minimize(
        vec![
            Variable::continuous("arm", 0.1, 0.3),
            Variable::integer("blades", 2, 5),
        ],
        2,
    );
    let baseline = vec![vec![0.2, 3.0], vec![0.25, 2.0], vec![0.2, 3.0]];
    let mut o = Nsga2::with_initial_designs(spec.clone(), small(), 4, baseline).unwrap();
    let first = o.ask(usize::MAX);
    assert_eq!(first.len(), 24);
    assert_eq!(first[0].x, vec![0.2, 3.0]);
    assert_eq!(first[1].x, vec![0.25, 2.0]);
    assert!(
        first[2..]
            .iter()
            .all(|c| c.x != vec![0.2, 3.0] && spec.variables[1].contains(c.x[1]))
    );
    let err = Nsga2::with_initial_designs(spec.clone(), small(), 4, vec![vec![0.2, 3.5]]).unwrap_err();
    assert!(
        matches!(&err, EvoError::BadDesign { index: 0, variable, .. } if variable == "blades"),
        "{err}"
    );
    let err = Nsga2::with_initial_designs(spec.clone(), small(), 4, vec![vec![0.5, 3.0]]).unwrap_err();
    assert!(err.to_string().contains("`arm`"), "{err}");
    assert!(Nsga2::with_initial_designs(spec.clone(), small(), 4, vec![vec![0.2]]).is_err());
    assert!(Nsga2::with_initial_designs(spec, small(), 4, vec![vec![0.2, 3.0]; 25]).is_err());
}

#[test]
fn children_name_the_population_members_they_were_bred_from() {
    let p = zdt1();
    // No crossover and no mutation: every child is a copy of its first parent, so the
    // recorded parents can be checked against the designs themselves.
    let cfg = Nsga2Config {
        crossover_prob: 0.0,
        mutation_prob: 0.0,
        eliminate_duplicates: false,
        ..small()
    };
    let mut opt = Nsga2::new(p.spec(), cfg, 7).unwrap();
    let first = opt.ask(usize::MAX);
    assert!(
        first.iter().all(|c| c.parents.is_empty()),
        "the initial population has no parents"
    );
    opt.tell(first.iter().map(|c| evaluate(p.as_ref(), c)).collect())
        .unwrap();
    for _ in 0..3 {
        let population: std::collections::HashMap<u64, Vec<f64>> =
            opt.population().iter().map(|i| (i.id, i.x.clone())).collect();
        let batch = opt.ask(usize::MAX);
        for c in &batch {
            assert_eq!(c.parents.len(), 2, "candidate {} names two parents", c.id);
            for id in &c.parents {
                assert!(population.contains_key(id), "parent {id} is a population member");
            }
            let copies = c.parents.iter().filter(|id| population[*id] == c.x).count();
            assert!(copies >= 1, "candidate {} is a copy of one of its parents", c.id);
        }
        // The parents survive a round trip through the saved state.
        let saved: Nsga2 = serde_json::from_str(&json(&opt)).unwrap();
        assert_eq!(saved.pending(), batch);
        opt.tell(batch.iter().map(|c| evaluate(p.as_ref(), c)).collect())
            .unwrap();
    }
    // With crossover, a child's parents still are population members of its breeding.
    let mut opt = Nsga2::new(p.spec(), small(), 7).unwrap();
    step(&mut opt, p.as_ref(), 1);
    let ids: Vec<u64> = opt.population().iter().map(|i| i.id).collect();
    let batch = opt.ask(usize::MAX);
    assert!(
        batch
            .iter()
            .all(|c| c.parents.len() == 2 && c.parents.iter().all(|i| ids.contains(i)))
    );
}

/// Racing within a batch: the kept candidates are the batch's best by NSGA-II's own
/// selection, checked against the indicators' independent non-dominated filter on a
/// constrained problem (BNH), feasible first.
#[test]
fn racing_keeps_the_non_dominated_feasible_candidates_and_changes_nothing() {
    let p = problems::by_name("bnh").unwrap();
    let mut opt = Nsga2::new(p.spec(), small(), 7).unwrap();
    step(&mut opt, p.as_ref(), 2);
    let batch = opt.ask(usize::MAX);
    let results: Vec<EvalResult> = batch.iter().map(|c| evaluate(p.as_ref(), c)).collect();
    let before = json(&opt);
    // the independent answer: the non-dominated set among the feasible results
    let feasible: Vec<(u64, Vec<f64>)> = results
        .iter()
        .filter_map(|r| match &r.outcome {
            Outcome::Evaluated {
                objectives,
                constraints,
            } if constraints.iter().all(|g| *g <= 0.0) => Some((r.id, objectives.clone())),
            _ => None,
        })
        .collect();
    let points: Vec<Vec<f64>> = feasible.iter().map(|f| f.1.clone()).collect();
    let front = flyby_evo::non_dominated(&points);
    let front_ids: std::collections::BTreeSet<u64> = front.iter().map(|&i| feasible[i].0).collect();
    assert!(!front_ids.is_empty() && front_ids.len() < results.len());
    let k = front_ids.len();
    let kept = opt.race(&results, k, 0).unwrap();
    assert_eq!(
        kept.iter().copied().collect::<std::collections::BTreeSet<u64>>(),
        front_ids
    );
    // one more place goes to a feasible candidate before any infeasible one
    let infeasible: Vec<u64> = results
        .iter()
        .filter(|r| !feasible.iter().any(|f| f.0 == r.id))
        .map(|r| r.id)
        .collect();
    if feasible.len() > k {
        let more = opt.race(&results, k + 1, 0).unwrap();
        assert!(!infeasible.contains(more.last().unwrap()));
    }
    // a pure function of the state and its inputs; the optimizer is untouched
    assert_eq!(opt.race(&results, k, 0).unwrap(), kept);
    assert_eq!(json(&opt), before);
    // only this batch's handed-out candidates, each once
    let mut twice = results.clone();
    twice.push(results[0].clone());
    assert!(matches!(
        opt.race(&twice, 2, 0),
        Err(EvoError::DuplicateResult { .. })
    ));
    let stranger = EvalResult::objectives(opt.pending()[0].id + 10_000, vec![0.0, 0.0]);
    assert!(matches!(
        opt.race(&[stranger], 1, 0),
        Err(EvoError::UnknownCandidate { .. })
    ));
}

/// Mixed fidelities: candidates told at a lower fidelity rank after every feasible candidate
/// told at full fidelity, even when their objectives dominate; at equal fidelity Pareto
/// dominance decides. Fidelity outside (0, 1] is refused, and an unraced study's state names
/// no fidelity at all.
#[test]
fn lower_fidelity_ranks_after_full_fidelity_and_bad_fidelity_is_refused() {
    let p = zdt1();
    let cfg = Nsga2Config {
        population: 12,
        ..Default::default()
    };
    let mut opt = Nsga2::new(p.spec(), cfg.clone(), 3).unwrap();
    step(&mut opt, p.as_ref(), 1);
    assert!(
        !json(&opt).contains("fidelity"),
        "a study without racing stores no fidelity"
    );
    let batch = opt.ask(usize::MAX);
    let bad = EvalResult::objectives(batch[0].id, vec![0.5, 0.5]).with_fidelity(0.0);
    assert!(matches!(opt.tell(vec![bad]), Err(EvoError::Fidelity { .. })));
    // half the batch at fidelity 0.25 with objectives better than anything (near the origin)
    let results: Vec<EvalResult> = batch
        .iter()
        .enumerate()
        .map(|(i, c)| {
            if i % 2 == 0 {
                EvalResult::objectives(c.id, vec![0.001 * i as f64, 0.001 * (20 - i) as f64])
                    .with_fidelity(0.25)
            } else {
                evaluate(p.as_ref(), c)
            }
        })
        .collect();
    opt.tell(results).unwrap();
    let pop = opt.population();
    let worst_full = pop
        .iter()
        .filter(|i| i.fidelity == 1.0)
        .map(|i| i.rank)
        .max()
        .unwrap();
    let low: Vec<_> = pop.iter().filter(|i| i.fidelity < 1.0).collect();
    // 12 full-fidelity (the last population) + 6 new: the low-fidelity ones do not survive
    // ahead of any full-fidelity one
    assert!(low.iter().all(|i| i.rank > worst_full));
    assert_eq!(pop.iter().filter(|i| i.fidelity == 1.0).count(), 12);
    // the state round-trips with the fidelities it holds
    let saved = json(&opt);
    let back: Nsga2 = serde_json::from_str(&saved).unwrap();
    assert_eq!(json(&back), saved);
}
