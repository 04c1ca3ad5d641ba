//! The README's quick start, as written there but with a smaller budget: its
//! commands (the `launch/` lines of its first `sh` block) run through the launch
//! scripts, and the PNG its last line opens is a real picture. Then
//! launch/load_run.py (README, Python) reads the same run directory, and what it
//! finds is held against what the Rust side reads from the same files.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::Duration;

use crate::common::{archive_rows, launch, metrics_of, repo_root, serial, steady, stderr, venv_python, wait_with_timeout, Start};
use shared::env::{ACT_DIM, EPISODE_STEPS, OBS_DIM};
use shared::recording::Recording;
use shared::slab::JobKind;

/// The README's stand-in for the run directory, replaced by a temporary one.
const README_RUN_DIR: &str = "runs/quickstart";
/// The generations the test runs instead of the README's.
const TEST_GENERATIONS: &str = "2";
/// A run of 2 tiny generations, with a learner's libtorch start-up, on a loaded machine.
const RUN_TIMEOUT: Duration = Duration::from_secs(600);
const REPORT_TIMEOUT: Duration = Duration::from_secs(120);
const LOADER_TIMEOUT: Duration = Duration::from_secs(300);
/// The command the README's block opens the PNG with.
const OPEN_COMMAND: &str = "xdg-open";
/// Colours a drawing of the maze has at least: background, walls, points.
const MIN_COLOURS: usize = 3;

/// The README's quick-start block: its lines, comments dropped.
fn readme_quick_start() -> Vec<Vec<String>> {
    let readme = std::fs::read_to_string(repo_root().join("README.md")).unwrap();
    let section = readme.split("\n## Quick start").nth(1).expect("a '## Quick start' section in README.md");
    let block = section.split("```sh\n").nth(1).and_then(|b| b.split("```").next()).expect("an sh block in the quick start");
    block
        .lines()
        .map(|l| l.split('#').next().unwrap().split_whitespace().map(str::to_string).collect::<Vec<_>>())
        .filter(|words| !words.is_empty())
        .collect()
}

struct QuickStart {
    _dir: tempfile::TempDir,
    run_dir: PathBuf,
    png: PathBuf,
}

/// Runs the README's commands once for the tests of this file.
fn quick_start() -> &'static QuickStart {
    static DONE: OnceLock<QuickStart> = OnceLock::new();
    DONE.get_or_init(|| {
        let _serial = serial();
        let dir = tempfile::tempdir().unwrap();
        let run_dir = dir.path().join("quickstart");
        let here = |w: &str| w.replace(README_RUN_DIR, run_dir.to_str().unwrap());
        let lines = readme_quick_start();
        let mut png = None;
        for words in &lines {
            let (program, args) = words.split_first().unwrap();
            // Each line works in the run directory, which the test moves to a temporary one.
            assert!(args.iter().any(|a| a.contains(README_RUN_DIR)), "a quick-start line outside {README_RUN_DIR}: {words:?}");
            let mut args: Vec<String> = args.iter().map(|a| here(a)).collect();
            if program == OPEN_COMMAND {
                png = Some(PathBuf::from(&args[0]));
                continue;
            }
            let script = program.strip_prefix("launch/").unwrap_or_else(|| panic!("the quick start runs {program}, not a launch/ script"));
            let timeout = if script == "run.sh" {
                let at = args.iter().position(|a| a == "--generations").expect("the quick start's run.sh sets --generations");
                args[at + 1] = TEST_GENERATIONS.to_string();
                // Tiny generations (a population of 8, 3 improved) beside the README's flags.
                args.extend(steady().iter().flat_map(|s| ["--set".to_string(), s.to_string()]));
                RUN_TIMEOUT
            } else {
                REPORT_TIMEOUT
            };
            // Output into files, not pipes: a pipe nobody reads would fill and block the script.
            let log = dir.path().join(format!("{script}.log"));
            let file = || std::fs::OpenOptions::new().create(true).append(true).open(&log).unwrap();
            let child = launch(script).args(&args).stdin(Stdio::null()).stdout(file()).stderr(file()).start();
            let out = wait_with_timeout(child, timeout);
            assert!(out.status.success(), "launch/{script} {}: {}", args.join(" "), std::fs::read_to_string(&log).unwrap_or_default());
        }
        let png = png.unwrap_or_else(|| panic!("the quick start's last line opens the PNG with {OPEN_COMMAND}: {lines:?}"));
        QuickStart { _dir: dir, run_dir, png }
    })
}

#[test]
fn the_quick_start_ends_with_a_png_of_the_archive() {
    let q = quick_start();
    assert!(q.png.starts_with(&q.run_dir), "{} is not in the run directory", q.png.display());
    let file = std::fs::File::open(&q.png).unwrap_or_else(|e| panic!("{}: {e}", q.png.display()));
    let mut reader = png::Decoder::new(file).read_info().unwrap_or_else(|e| panic!("{} is not a PNG: {e}", q.png.display()));
    let mut pixels = vec![0; reader.output_buffer_size()];
    // Every chunk's CRC is checked on the way.
    let info = reader.next_frame(&mut pixels).unwrap_or_else(|e| panic!("{} does not decode: {e}", q.png.display()));
    pixels.truncate(info.buffer_size());
    assert!(info.width > 0 && info.height > 0, "{}x{}", info.width, info.height);
    let channels = info.color_type.samples();
    let mut colours: BTreeMap<&[u8], usize> = BTreeMap::new();
    for p in pixels.chunks_exact(channels) {
        *colours.entry(p).or_default() += 1;
    }
    assert!(colours.len() >= MIN_COLOURS, "{} has {} colour(s): a blank picture", q.png.display(), colours.len());
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(q.run_dir.join("report/report.json")).unwrap()).unwrap();
    assert!(report["figures"].as_array().unwrap().iter().any(|f| Path::new(f.as_str().unwrap()) == q.png), "{report}");
    assert_eq!(report["generations"], TEST_GENERATIONS.parse::<u64>().unwrap(), "{report}");
}

fn python(code_or_args: &[&str]) -> serde_json::Value {
    // Output into a file, not a pipe, which a large answer would fill while we wait.
    let out_file = tempfile::NamedTempFile::new().unwrap();
    let child = Command::new(venv_python())
        .args(code_or_args)
        // No launch/__pycache__ left in the checkout by importing load_run.
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .current_dir(repo_root())
        .stdout(out_file.reopen().unwrap())
        .stderr(Stdio::piped())
        .start();
    let out = wait_with_timeout(child, LOADER_TIMEOUT);
    assert!(out.status.success(), "python {code_or_args:?}: {}", stderr(&out));
    let stdout = std::fs::read_to_string(out_file.path()).unwrap();
    serde_json::from_str(stdout.lines().last().unwrap_or_default()).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

/// What the module API gives, per slab, as plain JSON (floats as their f32 bits).
const PER_SLAB: &str = r#"
import json, sys
sys.path.insert(0, "launch")
import load_run
run = load_run.load(sys.argv[1])
e = run.episodes
bits = lambda a: a.astype("<f4").view("<u4").tolist()
print(json.dumps({
    "job_id": e["job_id"].tolist(),
    "generation": e["generation"].tolist(),
    "job_kind": e["job_kind"].tolist(),
    "job_kind_name": e["job_kind_name"].tolist(),
    "steps": e["steps"].tolist(),
    "bc": [bits(e[["final_bc_0", "final_bc_1"]].to_numpy()[i]) for i in range(len(e))],
    "goal_distance": bits(e["goal_distance"].to_numpy()),
    "obs_first": [bits(run.obs[i, 0]) for i in range(len(e))],
    "obs_last": [bits(run.obs[i, -1]) for i in range(len(e))],
    "act_last": [bits(run.act[i, -1]) for i in range(len(e))],
    "archive_xy": run.archive[["x", "y"]].to_numpy().tolist(),
    "metrics_episodes": run.metrics["episodes"].tolist(),
}))
"#;

fn f32_bits(v: &[f32]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits() as u64).collect()
}

fn u64s(v: &serde_json::Value) -> Vec<u64> {
    v.as_array().unwrap().iter().map(|x| x.as_u64().unwrap()).collect()
}

#[test]
fn the_python_loader_reads_what_the_rust_side_wrote() {
    let q = quick_start();
    let run_dir = q.run_dir.to_str().unwrap();
    let summary = python(&["launch/load_run.py", run_dir, "--json"]);
    let metrics = metrics_of(&q.run_dir);
    let archive = std::fs::read_to_string(q.run_dir.join("archive.csv")).unwrap();
    let rec = Recording::open(&q.run_dir.join("recording.mcap")).unwrap();
    let slabs: Vec<_> = rec.slabs().map(Result::unwrap).map(|s| s.slab).collect();
    assert!(!slabs.is_empty());

    assert_eq!(summary["generations"], metrics.len(), "{summary}");
    assert_eq!(summary["episodes"], metrics.last().unwrap()["episodes"], "{summary}");
    assert_eq!(summary["archive_rows"], archive_rows(&archive), "{summary}");
    assert_eq!(summary["slabs"], slabs.len(), "{summary}");
    assert_eq!(summary["run"]["run_id"], shared::config::RunConfig::load(&q.run_dir).unwrap().run.run_id, "{summary}");
    assert_eq!(u64s(&summary["arrays"]["obs"]["shape"]), [slabs.len() as u64, EPISODE_STEPS as u64 + 1, OBS_DIM as u64], "{summary}");
    assert_eq!(u64s(&summary["arrays"]["act"]["shape"]), [slabs.len() as u64, EPISODE_STEPS as u64, ACT_DIM as u64], "{summary}");

    // Slab by slab, every field the Rust struct has where the Rust side has it.
    let got = python(&["-c", PER_SLAB, run_dir]);
    let kinds: Vec<u64> = slabs.iter().map(|s| s.header.job_kind as u64).collect();
    assert_eq!(u64s(&got["job_id"]), slabs.iter().map(|s| s.header.job_id).collect::<Vec<_>>());
    assert_eq!(u64s(&got["generation"]), slabs.iter().map(|s| s.header.generation as u64).collect::<Vec<_>>());
    assert_eq!(u64s(&got["job_kind"]), kinds);
    let names: Vec<&str> = got["job_kind_name"].as_array().unwrap().iter().map(|n| n.as_str().unwrap()).collect();
    assert_eq!(names, slabs.iter().map(|s| JobKind::from_u32(s.header.job_kind).unwrap().name()).collect::<Vec<_>>());
    assert_eq!(u64s(&got["steps"]), vec![EPISODE_STEPS as u64; slabs.len()]);
    for (i, s) in slabs.iter().enumerate() {
        assert_eq!(u64s(&got["bc"][i]), f32_bits(&s.header.final_bc), "slab {i}: final_bc");
        assert_eq!(got["goal_distance"][i].as_u64().unwrap(), s.header.goal_distance.to_bits() as u64, "slab {i}: goal_distance");
        assert_eq!(u64s(&got["obs_first"][i]), f32_bits(&s.obs[0]), "slab {i}: obs[0]");
        assert_eq!(u64s(&got["obs_last"][i]), f32_bits(&s.obs[EPISODE_STEPS]), "slab {i}: obs[{EPISODE_STEPS}]");
        assert_eq!(u64s(&got["act_last"][i]), f32_bits(&s.act[EPISODE_STEPS - 1]), "slab {i}: act[{}]", EPISODE_STEPS - 1);
    }

    // archive.csv as the loader reads it: the BCs of the search's episodes, each the
    // final_bc of a recorded population or improved slab.
    let search_bcs: Vec<Vec<u64>> = slabs
        .iter()
        .filter(|s| matches!(JobKind::from_u32(s.header.job_kind), Some(JobKind::Population | JobKind::Improved)))
        .map(|s| f32_bits(&s.header.final_bc))
        .collect();
    let archive_xy = got["archive_xy"].as_array().unwrap();
    assert_eq!(archive_xy.len(), archive_rows(&archive));
    for (row, xy) in archive.lines().skip(1).zip(archive_xy) {
        let csv: Vec<f64> = row.split(',').take(2).map(|v| v.parse().unwrap()).collect();
        let py: Vec<f64> = xy.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(py, csv, "archive row {row}");
        let bc = f32_bits(&[csv[0] as f32, csv[1] as f32]);
        assert!(search_bcs.contains(&bc), "archive row {row} is no recorded slab's BC");
    }
    assert_eq!(u64s(&got["metrics_episodes"]), metrics.iter().map(|m| m["episodes"].as_u64().unwrap()).collect::<Vec<_>>());

    // A recording its recorder was killed in the middle of: the loader reads the
    // slabs of its whole chunks, as many as the Rust reader recovers.
    let cut = tempfile::tempdir().unwrap();
    for f in ["config.toml", "metrics.jsonl", "archive.csv"] {
        std::fs::copy(q.run_dir.join(f), cut.path().join(f)).unwrap();
    }
    let bytes = std::fs::read(q.run_dir.join("recording.mcap")).unwrap();
    // Into the middle of the last chunk that holds slabs (the last chunks may hold only
    // summaries): the slabs of the chunks before it are whole.
    let cut_path = cut.path().join("recording.mcap");
    let chunks: Vec<_> = crate::common::mcap_records(&bytes).into_iter().filter(|r| r.1 == crate::common::MCAP_OP_CHUNK).collect();
    let recovered = chunks
        .iter()
        .rev()
        .find_map(|&(at, _, len)| {
            std::fs::write(&cut_path, &bytes[..at + crate::common::MCAP_RECORD_PREFIX + len as usize / 2]).unwrap();
            let recovered = crate::common::recorded_slabs(&cut_path).expect("the Rust reader reads a cut recording");
            (recovered < slabs.len() as u64).then_some(recovered)
        })
        .expect("a chunk that holds slabs");
    let cut_summary = python(&["launch/load_run.py", cut.path().to_str().unwrap(), "--json"]);
    assert_eq!(cut_summary["slabs"], recovered, "{cut_summary}");
}
