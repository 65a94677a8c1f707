//! Every fuzz target survives a short campaign and reaches deep into its
//! reader, and every crash ever saved stays fixed. (`scripts/fuzz.sh N`
//! runs the long campaigns.)

use eomap_fuzz::{campaign, execute, regressions, targets, Target};

/// The target's outcomes of a 1,500-execution campaign; no crash allowed.
fn short_campaign(target: &dyn Target) -> std::collections::BTreeMap<String, u64> {
    let crashes = tempfile_dir();
    let r = campaign(target, 1500, 7, 2, &crashes);
    assert_eq!(r.executions, 1500);
    assert!(
        r.crashes.is_empty(),
        "{}: {:?} ({:?})",
        target.name(),
        r.crashes,
        r.outcomes
    );
    r.outcomes
}

fn tempfile_dir() -> std::path::PathBuf {
    std::env::temp_dir().join(format!("eomap-fuzz-smoke-{}", std::process::id()))
}

fn count(outcomes: &std::collections::BTreeMap<String, u64>, prefix: &str) -> u64 {
    outcomes
        .iter()
        .filter(|(k, _)| k.starts_with(prefix))
        .map(|(_, v)| v)
        .sum()
}

#[test]
fn every_target_survives_a_short_campaign_and_goes_deep() {
    for (name, target) in targets::all() {
        let target = match target {
            Ok(t) => t,
            Err(why) if std::env::var_os("EOMAP_REQUIRE_DATA").is_none() => {
                eprintln!("SKIP fuzz target {name}: {why}");
                continue;
            }
            Err(why) => panic!("{name}: {why}"),
        };
        let outcomes = short_campaign(target.as_ref());
        // Past the framing into the validation, and through it to the end.
        let (deep, refusals) = match name {
            "blob" => (count(&outcomes, "Ok, predicted"), outcomes.len() - 1),
            "wire" => (count(&outcomes, "Ok, queried"), outcomes.len() - 1),
            "tfrecord" => (count(&outcomes, "Ok, some"), outcomes.len() - 1),
            _ => (count(&outcomes, "Ok"), outcomes.len() - 1),
        };
        assert!(deep > 0, "{name} never got through: {outcomes:?}");
        assert!(refusals >= 3, "{name} met too few kinds of damage: {outcomes:?}");
    }
}

#[test]
fn saved_crashes_and_seeds_run_clean() {
    for (name, target) in targets::all() {
        let Ok(target) = target else { continue };
        for seed in target.seeds() {
            let outcome = execute(target.as_ref(), seed).unwrap_or_else(|p| panic!("{name} seed panicked: {p}"));
            assert!(outcome.starts_with("Ok"), "{name}: a seed is refused: {outcome}");
        }
        for (path, input) in regressions(name) {
            execute(target.as_ref(), &input).unwrap_or_else(|p| panic!("{}: {p}", path.display()));
        }
    }
}

#[test]
fn the_fix_up_crc_is_the_kernel_crc() {
    let bytes: Vec<u8> = (0..10_000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    assert_eq!(crc32fast::hash(&bytes), eomap::crc::crc32(bytes.iter().copied()));
}
