//! Property test of the study-file loader (issue 12: every parser and loader): the bundled
//! study with numbers replaced, lines dropped and bytes flipped gives `Ok` or an error, never a
//! panic, and whatever loads maps every genome inside its bounds without panicking.

use flyby_codesign::Study;
use proptest::prelude::*;

const QUICKSTART: &str = include_str!("../../../configs/studies/quickstart.toml");

fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|v| format!("{v:?}")),
        any::<i64>().prop_map(|v| v.to_string()),
        (-10.0f64..10.0).prop_map(|v| format!("{v}")),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-0.0".to_string()),
        Just("0".to_string()),
        Just("18446744073709551615".to_string()),
    ]
}

fn mutate(numbers: Vec<String>, drops: Vec<usize>, flips: Vec<(usize, u8)>) -> String {
    let mut numbers = numbers.into_iter();
    let mut lines: Vec<String> = QUICKSTART
        .lines()
        .map(|line| match line.find('=') {
            Some(eq)
                if line[eq + 1..]
                    .trim_start()
                    .starts_with(|c: char| c.is_ascii_digit() || c == '-') =>
            {
                match numbers.next() {
                    Some(n) => format!("{}= {n}", &line[..eq]),
                    None => line.to_string(),
                }
            }
            _ => line.to_string(),
        })
        .collect();
    for d in drops {
        if !lines.is_empty() {
            let i = d % lines.len();
            lines.remove(i);
        }
    }
    let mut bytes = lines.join("\n").into_bytes();
    for (i, b) in flips {
        if !bytes.is_empty() {
            let n = bytes.len();
            bytes[i % n] = b;
        }
    }
    String::from_utf8_lossy(&bytes).into_owned()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn mutated_study_files_load_or_fail_cleanly(
        numbers in proptest::collection::vec(number(), 0..12),
        drops in proptest::collection::vec(any::<usize>(), 0..3),
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..3),
        at in proptest::collection::vec(0.0f64..=1.0, 8),
    ) {
        let text = mutate(numbers, drops, flips);
        if let Ok(study) = Study::from_toml_str(&text, "fuzz.toml") {
            // Any genome inside the bounds maps (to a job or to margins or a reason).
            let x: Vec<f64> = study
                .genes
                .iter()
                .zip(at.iter().cycle())
                .map(|((g, lo, hi), t)| {
                    let v = lo + t * (hi - lo);
                    if g.is_integer() { v.round().clamp(*lo, *hi) } else { v }
                })
                .collect();
            let p = study.prepare(&x);
            prop_assert!(p.job.is_some() || p.reason.is_some());
        }
    }
}
