//! The `learner` binary as a user runs it: no environment variables needed,
//! exit code 2 and one line for bad input, JSON for info and bench.

use std::process::{Command, Output};

use shared::config::{DdpgConfig, Preset};

/// Seconds of `learner bench` measurement the bench test asks for.
const BENCH_SECONDS: f64 = 0.2;

fn learner(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_learner")).args(args).env_remove("LD_LIBRARY_PATH").output().expect("run learner")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn help_succeeds_and_names_the_subcommands() {
    let out = learner(&["--help"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let help = text(&out.stdout);
    assert!(help.contains("bench") && help.contains("info") && help.contains("--device"), "{help}");
}

#[test]
fn bad_input_is_one_line_and_exit_code_2() {
    for args in [&["frobnicate"][..], &["bench", "--seconds", "-1"], &["--device", "gpu", "info"], &["bench", "--preset", "nope"], &[]] {
        let out = learner(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", text(&out.stderr));
        let err = text(&out.stderr);
        assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
        assert!(err.starts_with("error: ") && err.trim_end().ends_with("(see 'learner --help')"), "{args:?}: {err}");
    }
    let err = text(&learner(&["bench", "--preset", "nope"]).stderr);
    assert!(err.contains("valid presets: paper, authors-code"), "{err}");
}

#[test]
fn info_prints_json_facts() {
    let out = learner(&["info", "--threads", "2"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(v["threads"], 2);
    let cuda = v["cuda_available"].as_bool().expect("cuda_available is a bool");
    assert_eq!(v["auto_device"], if cuda { "cuda:0" } else { "cpu" });
    assert!(v["tch_version"].is_string() && v["libtorch_version"].is_string(), "{v}");
}

#[test]
fn bench_prints_one_json_line_per_batch() {
    // One round over a small replay: the round's rates are the whole line's.
    let out = learner(&["bench", "--seconds", &BENCH_SECONDS.to_string(), "--batch", "8,16", "--replay", "10000", "--rounds", "1", "--device", "cpu"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let lines: Vec<serde_json::Value> = text(&out.stdout).lines().map(|l| serde_json::from_str(l).expect("JSON line")).collect();
    assert_eq!(lines.len(), 2);
    // Each side is timed in whole improvements of the preset's M updates, until
    // both together have had the seconds asked for.
    let m = DdpgConfig::preset(Preset::Paper).steps_per_improvement as u64;
    for (line, batch) in lines.iter().zip([8, 16]) {
        assert_eq!(line["batch"], batch);
        assert_eq!(line["target_ratio"], 0.9);
        assert_eq!(line["replay_transitions"], 10_000);
        let (real, bare) = (line["updates_per_s"]["median"].as_f64().unwrap(), line["bare_tch_updates_per_s"]["median"].as_f64().unwrap());
        assert!(real > 0.0 && bare > 0.0 && line["ratio"]["median"].as_f64().unwrap() > 0.0, "{line}");
        assert_eq!(line["updates_per_s"]["min"], line["updates_per_s"]["max"], "one round: {line}");
        let updates = line["updates"].as_u64().unwrap();
        assert!(updates >= m && updates % m == 0, "{updates} updates timed, not whole improvements of {m}: {line}");
        let timed_s = updates as f64 / real + updates as f64 / bare;
        assert!(timed_s >= BENCH_SECONDS, "{timed_s:.3} s timed of the {BENCH_SECONDS} s asked: {line}");
    }
}

#[test]
fn serve_outside_a_run_directory_fails_in_one_line() {
    let dir = std::env::temp_dir().join(format!("nsrl-no-run-{}", std::process::id()));
    let out = learner(&["serve", "--device", "cpu", "--run-dir", dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("error: ") && err.contains("run directory"), "{err}");
    assert!(out.stdout.is_empty(), "no summary before joining: {}", text(&out.stdout));
}
