//! Bad input files given to the offline tools, and their exit codes: recordings
//! written by the project's own writer and then damaged (lengths claiming 2^62
//! bytes, a 4 GiB string, a flipped opcode, a file cut in a chunk), a torn
//! metrics.jsonl, paths that are not what a tool needs. Bad input exits 2 with one
//! line naming the file; a failure while running exits 1.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::common::*;
use serde_json::Value;
use shared::recording::{RecordingWriter, RunInfo, WriterOptions};
use shared::slab::{env_code, JobKind, TrajectorySlab};

const RECORD_PREFIX: usize = MCAP_RECORD_PREFIX;
const OP_MESSAGE: u8 = 0x05;
const OP_METADATA: u8 = 0x0c;
/// Where a chunk's uncompressed size sits in its body (after two u64 times).
const CHUNK_UNCOMPRESSED_SIZE_AT: usize = 16;
const HUGE: u64 = 1 << 62;
/// Slabs in the recording, two to a chunk.
const SLABS: u64 = 6;
const EXIT_BAD_INPUT: i32 = 2;
const EXIT_RUNTIME: i32 = 1;

fn tool(name: &str, args: &[&str]) -> Output {
    Command::new(bin(name)).args(args).output().unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A closed recording of SLABS population slabs of ant-maze, written by the recorder's writer.
fn recording(dir: &Path) -> PathBuf {
    let path = dir.join("whole.mcap");
    let info = RunInfo { run_id: "0000c0de".into(), env: "ant-maze".into(), algo: "ns-ga".into(), seed: 1, ..RunInfo::default() };
    let options = WriterOptions { chunk_bytes: 2 * std::mem::size_of::<TrajectorySlab>() as u64, ..WriterOptions::default() };
    let mut w = RecordingWriter::create(&path, &info, options).unwrap();
    for i in 0..SLABS {
        let mut slab: Box<TrajectorySlab> = bytemuck::zeroed_box();
        slab.header.job_id = i;
        slab.header.sequence = i;
        slab.header.job_kind = JobKind::Population as u32;
        slab.header.env = env_code(shared::env::EnvName::AntMaze);
        slab.header.steps = 500;
        slab.header.final_bc = [i as f32, 1.0];
        w.write_slab(&slab, i).unwrap();
    }
    w.finish().unwrap();
    path
}

fn put_u64(bytes: &mut [u8], at: usize, v: u64) {
    bytes[at..at + 8].copy_from_slice(&v.to_le_bytes());
}

/// A stored (uncompressed, CRC-less) chunk record holding `content`.
fn stored_chunk(content: &[u8]) -> Vec<u8> {
    let mut body = vec![0; 16];
    body.extend_from_slice(&(content.len() as u64).to_le_bytes());
    body.extend_from_slice(&[0; 8]); // CRC (none) and an empty compression name
    body.extend_from_slice(&(content.len() as u64).to_le_bytes());
    body.extend_from_slice(content);
    [&[MCAP_OP_CHUNK][..], &(body.len() as u64).to_le_bytes(), &body].concat()
}

/// The damaged files, each with what its error must say.
fn crafted(dir: &Path, whole: &[u8]) -> Vec<(PathBuf, &'static str)> {
    let records = mcap_records(whole);
    let chunks: Vec<usize> = records.iter().filter(|r| r.1 == MCAP_OP_CHUNK).map(|r| r.0).collect();
    let data_end = mcap_whole_records_end(whole);
    let metadata = records.iter().find(|r| r.1 == OP_METADATA).unwrap().0;
    let mut files = Vec::new();
    let mut write = |name: &str, bytes: Vec<u8>, says: &'static str| {
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        files.push((path, says));
    };
    let mut b = whole.to_vec();
    put_u64(&mut b, chunks[2] + 1, HUGE);
    write("chunk-length-2e62.mcap", b, "4611686018427387904 bytes");
    let mut b = whole.to_vec();
    put_u64(&mut b, chunks[1] + RECORD_PREFIX + CHUNK_UNCOMPRESSED_SIZE_AT, HUGE);
    write("chunk-decompressed-2e62.mcap", b, "decompressed");
    // A record inside a chunk claiming 2^62 bytes, in place of the first chunk of messages.
    let inner = [&[OP_MESSAGE][..], &HUGE.to_le_bytes(), &[0; 22]].concat();
    write("record-in-chunk-2e62.mcap", [&whole[..chunks[1]], &stored_chunk(&inner), &whole[chunks[2]..data_end]].concat(), "4611686018427387904");
    let mut b = whole.to_vec();
    b[metadata + RECORD_PREFIX..][..4].copy_from_slice(&u32::MAX.to_le_bytes());
    write("string-4GiB.mcap", b, "metadata name");
    let mut b = whole.to_vec();
    b[chunks[1]] ^= 0xff;
    write("opcode-flipped.mcap", b, "opcode 0xf9");
    files
}

fn assert_one_line_naming(out: &Output, file: &Path, says: &str) {
    let text = stderr(out);
    assert_eq!(out.status.code(), Some(EXIT_BAD_INPUT), "{}: {text}", file.display());
    let last = text.lines().last().unwrap_or_default();
    assert!(last.starts_with("error: ") && last.contains(s(file)) && last.contains(says), "{}: {text}", file.display());
}

#[test]
fn damaged_recordings_exit_2_naming_the_file_and_the_damage() {
    let tmp = tempfile::tempdir().unwrap();
    let whole = std::fs::read(recording(tmp.path())).unwrap();
    for (file, says) in crafted(tmp.path(), &whole) {
        let check = tool("replay", &[s(&file), "--check"]);
        assert_one_line_naming(&check, &file, says);
        assert_eq!(stderr(&check).lines().count(), 1, "{}", stderr(&check));
        let out = tmp.path().join("report");
        assert_one_line_naming(&tool("replay", &[s(&file), "--report", "--out", s(&out)]), &file, says);
        let learn = tool("learn-offline", &[s(&file), "--preset", "paper", "--device", "cpu", "--policies", "1", "--steps", "1"]);
        assert_one_line_naming(&learn, &file, says);
    }
}

#[test]
fn a_recording_cut_in_a_chunk_reads_up_to_the_chunk_before() {
    let tmp = tempfile::tempdir().unwrap();
    let whole = std::fs::read(recording(tmp.path())).unwrap();
    let (at, _, len) = *mcap_records(&whole).iter().filter(|r| r.1 == MCAP_OP_CHUNK).nth(2).unwrap();
    let cut = tmp.path().join("cut.mcap");
    std::fs::write(&cut, &whole[..at + RECORD_PREFIX + len as usize / 2]).unwrap();
    let out = tool("replay", &[s(&cut), "--check"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    // The definitions' chunk and the first chunk of two slabs.
    assert_eq!((report["complete"].as_bool(), report["chunks"].as_u64(), report["slabs"].as_u64()), (Some(false), Some(2), Some(2)), "{report}");
    assert_eq!(report["recovered_bytes"].as_u64(), Some(at as u64), "{report}");
}

#[test]
fn replay_exits_2_on_bad_input_and_1_when_writing_fails() {
    let tmp = tempfile::tempdir().unwrap();
    let file = recording(tmp.path());
    let missing = tmp.path().join("missing.mcap");
    assert_one_line_naming(&tool("replay", &[s(&missing), "--check"]), &missing, "No such file");
    assert_eq!(tool("replay", &[s(&file)]).status.code(), Some(EXIT_BAD_INPUT), "no mode");
    assert_eq!(tool("replay", &[s(&file), "--check", "--bogus"]).status.code(), Some(EXIT_BAD_INPUT));
    let not_a_run = tmp.path().join("not-a-run");
    std::fs::create_dir(&not_a_run).unwrap();
    let out = tool("replay", &[s(&file), "--republish", "--run-dir", s(&not_a_run)]);
    assert_one_line_naming(&out, &not_a_run, "config.toml");
    assert_one_line_naming(&tool("replay", &[s(&not_a_run), "--report"]), &not_a_run, "holds no recording");

    // Outputs under a plain file cannot be written: a runtime failure.
    let blocker = tmp.path().join("a-file");
    std::fs::write(&blocker, "").unwrap();
    assert!(tool("replay", &[s(&file), "--check"]).status.success());
    let out_dir = blocker.join("out");
    for mode in [&["--report", "--out"][..], &["--export"]] {
        let argv = [&[s(&file)][..], mode, &[s(&out_dir)]].concat();
        let out = tool("replay", &argv);
        assert_eq!(out.status.code(), Some(EXIT_RUNTIME), "{argv:?}: {}", stderr(&out));
    }
}

/// An archive.csv with its header and no row: what `results` reads beside metrics.jsonl
/// to draw the median run's archive (a hand-made run directory has none).
fn write_empty_archive(run_dir: &std::path::Path) {
    std::fs::write(run_dir.join(shared::run_dir::ARCHIVE_FILE), format!("{}\n", shared::run_dir::ARCHIVE_HEADER)).unwrap();
}

/// A whole metrics.jsonl line, as the evolver writes one (shared::run_dir).
fn metrics_line(generation: u32) -> String {
    serde_json::to_string(&shared::run_dir::GenerationMetrics {
        generation,
        episodes: 8 * u64::from(generation + 1),
        wall_s: f64::from(generation + 1),
        best_goal_distance: 10.0,
        sims: 1,
        method: shared::run_dir::GaMetrics {},
        ..Default::default()
    })
    .unwrap()
}

#[test]
fn results_leaves_out_a_torn_last_line_and_exits_2_on_a_bad_one_in_the_middle() {
    let run = Run::init("ant-maze", 3, 5, TINY);
    let metrics = run.path().join("metrics.jsonl");
    let out_dir = run.path().join("results");
    let results = || tool("results", &[s(run.path()), "--out", s(&out_dir)]);
    write_empty_archive(run.path());

    // Two whole lines, then a line cut where the evolver died.
    let torn = &metrics_line(2)[..25];
    std::fs::write(&metrics, format!("{}\n{}\n{torn}", metrics_line(0), metrics_line(1))).unwrap();
    let out = results();
    assert!(out.status.success(), "{}", stderr(&out));
    let warning = stderr(&out);
    assert!(warning.lines().any(|l| l.contains(s(&metrics)) && l.contains("line 3") && l.contains("torn")), "{warning}");
    let json: Value = serde_json::from_str(&std::fs::read_to_string(out_dir.join("results.json")).unwrap()).unwrap();
    assert_eq!((json["runs"][0]["generations"].as_u64(), json["runs"][0]["torn_line"].as_u64()), (Some(2), Some(3)), "{json}");

    // The same cut line with more after it is damage.
    std::fs::write(&metrics, format!("{}\n{torn}\n{}\n", metrics_line(0), metrics_line(2))).unwrap();
    assert_one_line_naming(&results(), &metrics, "line 2");
}

#[test]
fn results_exits_2_on_bad_input_and_1_when_writing_fails() {
    let run = Run::init("ant-maze", 3, 5, TINY);
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("missing");
    assert_one_line_naming(&tool("results", &[s(&missing)]), &missing, "neither a run directory");
    assert_one_line_naming(&tool("results", &[s(tmp.path())]), tmp.path(), "holds none");
    assert_eq!(tool("results", &[]).status.code(), Some(EXIT_BAD_INPUT), "no run given");
    // A run directory without metrics.jsonl yet.
    assert_one_line_naming(&tool("results", &[s(run.path())]), run.path(), "metrics.jsonl");

    std::fs::write(run.path().join("metrics.jsonl"), metrics_line(0) + "\n").unwrap();
    write_empty_archive(run.path());
    let blocker = tmp.path().join("a-file");
    std::fs::write(&blocker, "").unwrap();
    let out = tool("results", &[s(run.path()), "--out", s(&blocker.join("out"))]);
    assert_eq!(out.status.code(), Some(EXIT_RUNTIME), "{}", stderr(&out));
}
