//! `launch/run.sh --set KEY=VALUE` end to end: the values reach config.toml and the run
//! itself (the population's size, the novelty's k), and a bad key, a value of the
//! wrong type, one out of its range or against another field is refused on one line
//! naming the key (exit 2) before anything of a run exists.

use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

use crate::common::*;
use shared::config::{Preset, RunConfig};

const TIMEOUT: Duration = Duration::from_secs(180);
const EXIT_BAD_INPUT: i32 = 2;
const POPULATION: usize = 6;
const NOVELTY_K: usize = 3;
/// rl.k is NS-RL's, which NS-GA (its ablation) takes too: set, it must reach config.toml.
const SETS: &[&str] = &["ga.population=6", "novelty.k=3", "rl.k=3"];
/// Novelty in archive.csv is written in full; recomputed here from the BCs written
/// beside it, in the same f64 arithmetic, up to the order of the sum.
const NOVELTY_TOLERANCE: f64 = 1e-9;

/// (x, y, generation, novelty) of each archive.csv row.
fn archive_points(archive: &str) -> Vec<([f64; 2], u64, f64)> {
    archive
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            ([f[0].parse().unwrap(), f[1].parse().unwrap()], f[2].parse().unwrap(), f[4].parse().unwrap())
        })
        .collect()
}

/// Mean distance from `bc` to its `k` nearest in `others` (docs/reference.md#novelty).
fn novelty(bc: [f64; 2], others: &[[f64; 2]], k: usize) -> f64 {
    let mut d: Vec<f64> = others.iter().map(|o| (bc[0] - o[0]).hypot(bc[1] - o[1])).collect();
    d.sort_by(f64::total_cmp);
    let k = k.min(d.len());
    d[..k].iter().sum::<f64>() / k as f64
}

#[test]
fn set_values_reach_config_toml_and_the_run() {
    let _serial = serial();
    let run = ShRun::new();
    let mut args = vec!["ant-maze", "--algo", "ns-ga", "--sims", "1", "--generations", "2", "--seed", "8", "--no-record"];
    args.extend(set_flags(SETS));
    let (code, log) = run.run(&args, "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    run.assert_gone();

    // config.toml: the preset's numbers but for the three set.
    let cfg = run.config();
    let mut expected = RunConfig::from_preset(cfg.run.clone(), Preset::Paper);
    (expected.ga.population, expected.novelty.k, expected.rl.k) = (POPULATION, NOVELTY_K, 3);
    assert_eq!(cfg, expected);

    // The run: 6 episodes a generation.
    let metrics = run.metrics();
    assert_eq!(metrics.iter().map(|m| m["episodes"].as_u64().unwrap()).collect::<Vec<_>>(), [6, 12]);
    assert!(metrics.iter().all(|m| m["sim_episodes"]["0"] == POPULATION), "{metrics:?}");
    // Generation 1 was scored by its 3 nearest in generation 0's archive, not all 6.
    let points = archive_points(&run.archive());
    assert_eq!(points.len(), 2 * POPULATION);
    let first: Vec<[f64; 2]> = points.iter().filter(|p| p.1 == 0).map(|p| p.0).collect();
    let mut unlike_all = 0;
    for &(bc, _, got) in points.iter().filter(|p| p.1 == 1) {
        let want = novelty(bc, &first, NOVELTY_K);
        assert!((got - want).abs() <= NOVELTY_TOLERANCE * want.max(1.0), "novelty {got}, expected {want} from the 3 nearest");
        if (got - novelty(bc, &first, POPULATION)).abs() > NOVELTY_TOLERANCE * want.max(1.0) {
            unlike_all += 1;
        }
    }
    assert!(unlike_all > 0, "k = 3 and k = 6 gave the same novelty everywhere: the test tells nothing");
}

/// Files and folders in `dir` (none when it does not exist).
fn entries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir).map(|d| d.map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect()).unwrap_or_default()
}

#[test]
fn bad_set_values_are_refused_on_one_line_before_any_process_starts() {
    let _serial = serial();
    // A private iceoryx2 user root ($XDG_RUNTIME_DIR/nsrl): what a refused start
    // leaves there is this test's alone, and run.sh's stale-run sweep sees no one else's.
    let runtime = tempfile::tempdir().unwrap();
    let cases: [(&[&str], &str); 7] = [
        (&["ga.populatoin=6"], "unknown key \"populatoin\""),
        (&["ga.population=lots"], "ga.population = lots is not a number"),
        (&["ga.population=1"], "ga.population = 1 is out of range: 2..=10000"),
        (&["novelty.k=0"], "novelty.k = 0 is out of range"),
        (&["run.stop_at_goal=3"], "run.stop_at_goal"),
        (&["es.sigma=0.1"], "[es] holds settings of ns-es only, and this run is ns-ga"),
        (&["run.preset=authors-code"], "--preset"),
    ];
    for (sets, says) in cases {
        let run = ShRun::new();
        let mut args = vec!["ant-maze", "--algo", "ns-ga", "--sims", "1"];
        args.extend(set_flags(sets));
        let out = run.command(&args).env("XDG_RUNTIME_DIR", runtime.path()).stdout(Stdio::piped()).stderr(Stdio::piped()).output().unwrap();
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(EXIT_BAD_INPUT), "{sets:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{sets:?}: {err}");
        assert!(err.contains(says), "{sets:?}: {err}");
        assert!(out.stdout.is_empty(), "{sets:?}: {}", String::from_utf8_lossy(&out.stdout));
        // No run directory, not even half of one; no run in the iceoryx2 root.
        assert_eq!(entries(run.parent()), Vec::<String>::new(), "{sets:?}");
        assert_eq!(entries(&runtime.path().join("nsrl")), Vec::<String>::new(), "{sets:?}");
    }
}
