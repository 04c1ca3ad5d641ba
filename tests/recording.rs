//! Recordings: a real recorder process over real shared memory, and the tools that
//! read what it wrote (replay, learn-offline, launch/replay.sh).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::Duration;

use crate::common::*;
use serde_json::Value;

const GENERATIONS: u32 = 3;
const POPULATION: usize = 8;
const TIMEOUT: Duration = Duration::from_secs(180);
/// Where `sequence` sits in a slab's header (checked against the exported layout).
const SEQUENCE_FIELD: &str = "header.sequence";

/// The recorded runs kill no sim and count every slab: [`steady`]'s settings.
fn sets() -> Vec<&'static str> {
    steady()
}

/// A run directory made by `evolver init`, under cargo's tmp dir so that a fixture can outlive a test.
fn init_run(dir: &Path, seed: u64, generations: u32) -> String {
    let mut cmd = Command::new(bin("evolver"));
    cmd.args(["init", "--run-dir"]).arg(dir).args(["--env", "ant-maze", "--algo", "ns-ga", "--no-stop-at-goal"]);
    cmd.args(["--seed", &seed.to_string(), "--generations", &generations.to_string()]);
    for s in sets() {
        cmd.args(["--set", s]);
    }
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "init: {}", stderr(&out));
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

fn spawn(name: &str, args: &[&str], run_dir: &Path) -> Started {
    Command::new(bin(name)).args(args).arg("--run-dir").arg(run_dir).stdout(Stdio::piped()).stderr(Stdio::piped()).start()
}

/// Starts a recorder and returns once it has joined the run (its first line).
fn start_recorder(run_dir: &Path, extra: &[&str]) -> Started {
    start_and_wait("recorder", extra, run_dir, "recording run")
}

fn sim(run_dir: &Path, id: u32) -> Started {
    Command::new(bin("sim-pool"))
        .args(["serve", "--sim-id", &id.to_string(), "--run-dir"])
        .arg(run_dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .start()
}

fn cleanup(run_dir: &Path) {
    let out = Command::new(bin("evolver")).args(["cleanup", "--run-dir"]).arg(run_dir).output().unwrap();
    assert!(out.status.success(), "cleanup: {}", stderr(&out));
}

fn last_json(out: &Output) -> Value {
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().last().unwrap_or_else(|| panic!("no output; stderr: {}", stderr(out)));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"))
}

fn replay(args: &[&str]) -> Output {
    Command::new(bin("replay")).args(args).output().unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A recorded run shared by the tests that only read it: 3 generations of 8 on two sims.
struct Fixture {
    dir: PathBuf,
    recording: PathBuf,
    /// The recorder's last line: its own count of what it wrote and missed.
    recorder: Value,
}

static FIXTURE_DIR: OnceLock<PathBuf> = OnceLock::new();

/// Removes the fixture's directory when the test binary exits (statics are never dropped).
extern "C" fn remove_fixture_dir() {
    if let Some(dir) = FIXTURE_DIR.get() {
        let _ = std::fs::remove_dir_all(dir);
    }
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let _serial = serial();
        let dir = FIXTURE_DIR.get_or_init(|| tempfile::tempdir().unwrap().keep()).clone();
        // SAFETY: registers a plain function with no arguments to run at exit.
        assert_eq!(unsafe { libc::atexit(remove_fixture_dir) }, 0);
        init_run(&dir, 11, GENERATIONS);
        let recorder = start_recorder(&dir, &[]);
        let sims = [sim(&dir, 0), sim(&dir, 1)];
        let evolver = spawn("evolver", &["run"], &dir);
        let out = wait_with_timeout(evolver, TIMEOUT);
        assert!(out.status.success(), "evolver: {}", stderr(&out));
        for s in sims {
            assert!(wait_with_timeout(s, TIMEOUT).status.success());
        }
        let out = wait_with_timeout(recorder, TIMEOUT);
        assert!(out.status.success(), "recorder failed");
        let recorder = last_json(&out);
        cleanup(&dir);
        Fixture { recording: dir.join("recording.mcap"), dir, recorder }
    })
}

/// The exported slabs of a recording, and the byte offset and size of a header field.
struct Export {
    slabs: Vec<u8>,
    slab_size: usize,
    layout: Value,
    summaries: String,
}

impl Export {
    fn field(&self, name: &str) -> (usize, usize) {
        let f = self.layout["fields"].as_array().unwrap().iter().find(|f| f["name"] == name).unwrap_or_else(|| panic!("no field {name}"));
        (f["offset"].as_u64().unwrap() as usize, f["size"].as_u64().unwrap() as usize)
    }

    fn count(&self) -> usize {
        self.slabs.len() / self.slab_size
    }

    fn slab(&self, i: usize) -> &[u8] {
        &self.slabs[i * self.slab_size..][..self.slab_size]
    }

    fn u32_of(&self, i: usize, name: &str) -> u32 {
        let (at, size) = self.field(name);
        assert_eq!(size, 4);
        u32::from_le_bytes(self.slab(i)[at..at + 4].try_into().unwrap())
    }

    fn f32s_of(&self, i: usize, name: &str) -> Vec<f32> {
        let (at, size) = self.field(name);
        self.slab(i)[at..at + size].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
    }
}

fn export(recording: &Path, dir: &Path) -> Export {
    let out = replay(&[s(recording), "--export", s(dir)]);
    assert!(out.status.success(), "export: {}", stderr(&out));
    let layout: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("slabs.layout.json")).unwrap()).unwrap();
    let slab_size = layout["size"].as_u64().unwrap() as usize;
    let slabs = std::fs::read(dir.join("slabs.bin")).unwrap();
    assert_eq!(slabs.len() % slab_size, 0);
    Export { slabs, slab_size, layout, summaries: std::fs::read_to_string(dir.join("summaries.jsonl")).unwrap() }
}

#[test]
fn a_recorded_run_holds_every_slab_and_summary() {
    let f = fixture();
    let episodes = GENERATIONS as u64 * POPULATION as u64;
    assert_eq!(f.recorder["exit"], "run-over", "{}", f.recorder);
    assert_eq!(f.recorder["slabs"], episodes, "{}", f.recorder);
    assert_eq!(f.recorder["summaries"], GENERATIONS, "{}", f.recorder);
    assert_eq!(f.recorder["missed_slabs"], 0, "{}", f.recorder);
    // Each generation's population, as the evolver published it.
    assert_eq!(f.recorder["populations"], GENERATIONS, "{}", f.recorder);
    assert_eq!(f.recorder["incomplete_populations"], 0, "{}", f.recorder);

    // The file is closed, and reading it finds what the recorder says it wrote.
    let out = replay(&[s(&f.recording), "--check"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let check = last_json(&out);
    assert_eq!(check["complete"], true, "{check}");
    assert_eq!(check["lost_bytes"], 0, "{check}");
    assert_eq!(check["slabs"], episodes, "{check}");
    assert_eq!(check["summaries"], GENERATIONS, "{check}");
    assert_eq!(check["populations"], GENERATIONS, "{check}");
    assert_eq!(check["file_bytes"], f.recorder["file_bytes"], "{check}");

    let tmp = tempfile::tempdir().unwrap();
    let ex = export(&f.recording, tmp.path());
    assert_eq!(ex.count() as u64, episodes);
    // The summaries are metrics.jsonl's lines, byte for byte.
    assert_eq!(ex.summaries, std::fs::read_to_string(f.dir.join("metrics.jsonl")).unwrap());
    // ... and the summary schema names exactly the keys those lines have.
    let schema: Value = serde_json::from_str(&std::fs::read_to_string(tmp.path().join("summaries.schema.json")).unwrap()).unwrap();
    let first: BTreeMap<String, Value> = serde_json::from_str(ex.summaries.lines().next().unwrap()).unwrap();
    let schema_keys: Vec<&String> = schema["properties"].as_object().unwrap().keys().collect();
    assert_eq!(first.keys().collect::<Vec<_>>(), schema_keys, "metrics.jsonl and the recording's summary schema disagree: update shared::recording::SUMMARY_KEYS");

    // Every BC the evolver put in its archive is a recorded slab's final (x, y), and
    // the other way round: the slabs are the ones the sims published.
    let mut recorded: Vec<(u32, u32, u32)> =
        (0..ex.count()).map(|i| {
            let bc = ex.f32s_of(i, "header.final_bc");
            (ex.u32_of(i, "header.generation"), bc[0].to_bits(), bc[1].to_bits())
        }).collect();
    let archive = std::fs::read_to_string(f.dir.join("archive.csv")).unwrap();
    let mut archived: Vec<(u32, u32, u32)> = archive
        .lines()
        .skip(1)
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            let x: f64 = c[0].parse().unwrap();
            let y: f64 = c[1].parse().unwrap();
            (c[2].parse().unwrap(), (x as f32).to_bits(), (y as f32).to_bits())
        })
        .collect();
    recorded.sort();
    archived.sort();
    assert_eq!(recorded, archived);
    // Each sim's slabs come in order, numbered from 0: nothing lost, nothing twice.
    let mut per_sim: BTreeMap<u32, Vec<u64>> = BTreeMap::new();
    let (seq_at, _) = ex.field(SEQUENCE_FIELD);
    for i in 0..ex.count() {
        let seq = u64::from_le_bytes(ex.slab(i)[seq_at..seq_at + 8].try_into().unwrap());
        per_sim.entry(ex.u32_of(i, "header.sim_id")).or_default().push(seq);
    }
    for (sim, seqs) in &per_sim {
        assert_eq!(*seqs, (0..seqs.len() as u64).collect::<Vec<_>>(), "sim {sim}");
    }
}

/// Starts a process of the run and returns once a line of its stderr says `started`,
/// i.e. once it has joined the run and nothing published afterwards can miss it.
fn start_and_wait(name: &str, args: &[&str], run_dir: &Path, started: &str) -> Started {
    let mut child = spawn(name, args, run_dir);
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut said = String::new();
    while !said.lines().last().is_some_and(|l| l.contains(started)) {
        let n = err.read_line(&mut said).unwrap();
        assert!(n > 0, "{name} did not start: {said}");
    }
    // Keep draining its stderr so that it never blocks on a full pipe.
    std::thread::spawn(move || {
        let mut rest = String::new();
        let _ = err.read_to_string(&mut rest);
    });
    child
}

/// Header fields `--republish` rewrites; every other byte of a slab goes out as recorded.
const REWRITTEN: [&str; 4] = ["header.run_id", "header.job_kind", "header.sim_id", SEQUENCE_FIELD];
const REPLAYED_KIND: u32 = 4;

#[test]
fn republished_slabs_feed_a_live_runs_learner_and_leave_its_search_alone() {
    let f = fixture();
    let _serial = serial();
    let original = tempfile::tempdir().unwrap();
    let original = export(&f.recording, original.path());
    let replayed = original.count() as u64;

    // A live run of the fixture's very config and seed, waiting for sims; the replay
    // publishes the fixture's recording into it before any sim joins.
    let live = tempfile::tempdir().unwrap();
    let live_id = init_run(live.path(), 11, GENERATIONS);
    let recorder = start_recorder(live.path(), &[]);
    let learner = start_and_wait("learner", &["serve", "--learner-id", "0"], live.path(), "joined run");
    let evolver = start_and_wait("evolver", &["run"], live.path(), &format!("run {live_id} in"));
    let out = Command::new(bin("replay"))
        .args([s(&f.recording), "--republish", "--pace", "max", "--run-dir", s(live.path())])
        .output()
        .unwrap();
    assert!(out.status.success(), "republish: {}", stderr(&out));
    assert_eq!(last_json(&out)["republished"], replayed);
    let sims = [sim(live.path(), 0), sim(live.path(), 1)];
    assert!(wait_with_timeout(evolver, TIMEOUT).status.success(), "evolver failed");
    for s in sims {
        assert!(wait_with_timeout(s, TIMEOUT).status.success());
    }

    // The evolver counted the replayed slabs and took none for a result: its search
    // is the fixture's, BC for BC.
    let metrics = std::fs::read_to_string(live.path().join("metrics.jsonl")).unwrap();
    let last: Value = serde_json::from_str(metrics.lines().last().unwrap()).unwrap();
    assert_eq!(last["replayed_slabs"], replayed, "{last}");
    assert_eq!(last["episodes"], GENERATIONS as usize * POPULATION, "{last}");
    assert_eq!(last["lost_slabs"], 0, "{last}");
    assert_eq!(
        std::fs::read_to_string(live.path().join("archive.csv")).unwrap(),
        std::fs::read_to_string(f.dir.join("archive.csv")).unwrap(),
        "replayed slabs changed the search"
    );

    // The learner took both, the replayed episodes and the run's own: every slab the
    // recorder saw (a job the evolver re-issued on a busy machine is a slab more).
    let out = wait_with_timeout(learner, TIMEOUT);
    assert!(out.status.success(), "learner: {}", stderr(&out));
    let summary = last_json(&out);
    let out = wait_with_timeout(recorder, TIMEOUT);
    assert!(out.status.success());
    let rec = last_json(&out);
    assert_eq!(rec["missed_slabs"], 0, "{rec}");
    let slabs = rec["slabs"].as_u64().unwrap();
    assert!(slabs >= 2 * replayed, "{rec}");
    assert_eq!(summary["replayed_slabs"], replayed, "{summary}");
    assert_eq!(summary["slabs"], slabs, "{summary} {rec}");
    assert_eq!(summary["lost_slabs"], 0, "{summary}");
    // A re-issued job's second slab is a copy of a job id: it enters the replay once.
    assert_eq!(summary["transitions"], (slabs - summary["duplicate_slabs"].as_u64().unwrap()) * 500, "{summary}");
    cleanup(live.path());

    // Recorded again by the live run's recorder: the replayed slabs are the originals,
    // in order, but for the fields that make them the live run's replayed slabs.
    let again = tempfile::tempdir().unwrap();
    let again = export(&live.path().join("recording.mcap"), again.path());
    let replayed_at: Vec<usize> = (0..again.count()).filter(|&i| again.u32_of(i, "header.job_kind") == REPLAYED_KIND).collect();
    assert_eq!(replayed_at.len(), original.count());
    let live_id = u64::from_str_radix(&live_id, 16).unwrap();
    let (run_at, _) = again.field("header.run_id");
    let (seq_at, _) = again.field(SEQUENCE_FIELD);
    let stream = again.u32_of(replayed_at[0], "header.sim_id");
    assert!(stream >= 1 << 31, "replayed slabs use sim id {stream}, which a real sim could have");
    for (n, &i) in replayed_at.iter().enumerate() {
        let slab = again.slab(i);
        assert_eq!(u64::from_le_bytes(slab[run_at..run_at + 8].try_into().unwrap()), live_id);
        assert_eq!(u64::from_le_bytes(slab[seq_at..seq_at + 8].try_into().unwrap()), n as u64);
        assert_eq!(again.u32_of(i, "header.sim_id"), stream);
        let (mut a, mut b) = (slab.to_vec(), original.slab(n).to_vec());
        for field in REWRITTEN {
            let (at, size) = again.field(field);
            a[at..at + size].fill(0);
            b[at..at + size].fill(0);
        }
        assert!(a == b, "replayed slab {n} differs from the recorded one beyond the rewritten fields");
    }
}

#[test]
fn republish_refuses_its_own_run_and_another_env() {
    let f = fixture();
    let _serial = serial();
    // The run's learners already hold its own episodes.
    let out = replay(&[s(&f.recording), "--republish", "--run-dir", s(&f.dir)]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("very run"), "{}", stderr(&out));

    let push = tempfile::tempdir().unwrap();
    let out = Command::new(bin("evolver")).args(["init", "--run-dir"]).arg(push.path()).args(["--env", "ant-push"]).output().unwrap();
    assert!(out.status.success(), "init: {}", stderr(&out));
    let out = replay(&[s(&f.recording), "--republish", "--run-dir", s(push.path())]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("same env"), "{}", stderr(&out));
}

/// Width, height, share of non-white pixels and number of colours of a PNG, decoded
/// by Python's zlib (this machine's Python; the figures are 8-bit RGB).
fn png_stats(path: &Path) -> Value {
    const DECODE: &str = r#"
import json, struct, sys, zlib
data = open(sys.argv[1], 'rb').read()
assert data[:8] == b'\x89PNG\r\n\x1a\n', 'not a PNG'
pos, idat, w, h = 8, b'', 0, 0
while pos < len(data):
    n, kind = struct.unpack('>I4s', data[pos:pos + 8])
    body = data[pos + 8:pos + 8 + n]
    if kind == b'IHDR':
        w, h, depth, color = struct.unpack('>IIBB', body[:10])
        assert (depth, color) == (8, 2), (depth, color)
    elif kind == b'IDAT':
        idat += body
    pos += 12 + n
raw, stride, prev, rows = zlib.decompress(idat), 3 * w, bytearray(3 * w), []
for y in range(h):
    f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
    for i in range(stride):
        a = line[i - 3] if i >= 3 else 0
        b, c = prev[i], prev[i - 3] if i >= 3 else 0
        if f == 1: line[i] = (line[i] + a) & 255
        elif f == 2: line[i] = (line[i] + b) & 255
        elif f == 3: line[i] = (line[i] + (a + b) // 2) & 255
        elif f == 4:
            p = a + b - c
            pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
            line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
    rows.append(bytes(line))
    prev = line
pixels = [r[i:i + 3] for r in rows for i in range(0, stride, 3)]
white = sum(1 for p in pixels if p == b'\xff\xff\xff')
print(json.dumps({'width': w, 'height': h, 'non_white': 1 - white / len(pixels), 'colours': len(set(pixels))}))
"#;
    let out = Command::new("python3").arg("-c").arg(DECODE).arg(path).output().expect("python3 (part of this machine) decodes the PNGs");
    assert!(out.status.success(), "{}: {}", path.display(), stderr(&out));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn report_prints_a_summary_and_draws_the_figures() {
    let f = fixture();
    let out_dir = tempfile::tempdir().unwrap();
    let out = launch("replay.sh").arg(&f.recording).args(["--report", "--out"]).arg(out_dir.path()).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    let episodes = GENERATIONS as usize * POPULATION;
    assert!(text.contains(&format!("episodes: {episodes} recorded")), "{text}");
    assert!(text.contains(&format!("generations: {GENERATIONS}")), "{text}");
    assert!(text.contains("best goal distance: ") && text.contains("first success: "), "{text}");
    // An ns-ga run has no improvement step: Fig. 4 is skipped, and it says why.
    assert!(text.contains("skipped k novelty figure") && text.contains("null"), "{text}");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(out_dir.path().join("report.json")).unwrap()).unwrap();
    assert_eq!(report["episodes"], episodes);
    let best = report["best"]["goal_distance"].as_f64().unwrap();
    let metrics = std::fs::read_to_string(f.dir.join("metrics.jsonl")).unwrap();
    let last: Value = serde_json::from_str(metrics.lines().last().unwrap()).unwrap();
    assert!((best - last["best_goal_distance"].as_f64().unwrap()).abs() < 1e-4, "{best} vs {last}");

    let figures = report["figures"].as_array().unwrap();
    assert_eq!(figures.len(), 5, "{report}");
    for (fig, pct) in figures.iter().zip(["020", "040", "060", "080", "100"]) {
        let path = PathBuf::from(fig.as_str().unwrap());
        assert!(path.ends_with(format!("archive_{pct}pct.png")), "{}", path.display());
        let st = png_stats(&path);
        assert_eq!((st["width"].as_u64(), st["height"].as_u64()), (Some(760), Some(820)), "{st}");
        // Walls, points, text and legend: far from blank, and in several colours.
        let share = st["non_white"].as_f64().unwrap();
        assert!(share > 0.2 && share < 0.9, "{}: {st}", path.display());
        assert!(st["colours"].as_u64().unwrap() >= 5, "{st}");
    }
}

/// `launch/replay.sh --to-learner` on the fixture, 2 policies of 10 updates each
/// towards `goal` (default: the maze's): its JSON lines and where it saved them.
fn learn_offline(f: &Fixture, goal: Option<&str>) -> (Vec<Value>, tempfile::TempDir) {
    let save = tempfile::tempdir().unwrap();
    let mut cmd = launch("replay.sh");
    cmd.arg(&f.recording).args(["--to-learner", "--steps", "10", "--policies", "2", "--device", "cpu", "--save"]).arg(save.path());
    if let Some(goal) = goal {
        cmd.args(["--goal", goal]);
    }
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    (String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect(), save)
}

fn first_improved(save: &tempfile::TempDir) -> Vec<u8> {
    std::fs::read(save.path().join("improved-0.f32")).unwrap()
}

#[test]
fn learn_offline_trains_from_the_recording() {
    let f = fixture();
    let (lines, save) = learn_offline(f, None);
    assert_eq!(lines[0]["event"], "replay");
    let episodes = GENERATIONS as u64 * POPULATION as u64;
    assert_eq!(lines[0]["episodes"], episodes);
    assert_eq!(lines[0]["transitions"], episodes * 500);
    let improved: Vec<&Value> = lines.iter().filter(|l| l["event"] == "improve").collect();
    assert_eq!(improved.len(), 2);
    for l in &improved {
        assert_eq!(l["updates"], 10, "{l}");
        assert!(l["critic_loss"].as_f64().unwrap().is_finite(), "{l}");
        // The goal defaults to the maze's.
        assert_eq!(l["goal"], serde_json::json!([0.0, 16.0]), "{l}");
    }
    // The training is a function of the recording, the seed and the goal: the same
    // again gives the same policy, another goal another. (That DDPG learns to reach
    // its goal is shown on a point mass, in learner/src/ddpg.rs.)
    let (_, again) = learn_offline(f, None);
    assert!(first_improved(&again) == first_improved(&save), "the same training twice gave two policies");
    let (other, elsewhere) = learn_offline(f, Some("-16,0"));
    assert_eq!(other[1]["goal"], serde_json::json!([-16.0, 0.0]), "{}", other[1]);
    assert!(first_improved(&elsewhere) != first_improved(&save), "the goal did not steer the training");
    assert_eq!(lines.last().unwrap()["event"], "done");
    // The improved policies are files sim-pool evaluates.
    let csv = save.path().join("rollout.csv");
    let out = Command::new(bin("sim-pool"))
        .args(["rollout", "--env", "ant-maze", "--seed", "1", "--policy"])
        .arg(save.path().join("improved-0.f32"))
        .arg("--out")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 502);
}

/// `learn-offline --set ddpg.KEY=VALUE`: the setting takes effect (another tau trains
/// another policy from the same recording and seed); other sections and values out
/// of range are refused as bad input, naming the key.
#[test]
fn learn_offline_takes_ddpg_settings_with_set() {
    let f = fixture();
    let improved = |sets: &[&str]| {
        let save = tempfile::tempdir().unwrap();
        let mut cmd = Command::new(bin("learn-offline"));
        cmd.arg(&f.recording).args(["--steps", "10", "--policies", "1", "--device", "cpu", "--save"]).arg(save.path());
        for s in sets {
            cmd.args(["--set", s]);
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        first_improved(&save)
    };
    let default = improved(&[]);
    assert!(improved(&["ddpg.tau=0.5"]) != default, "--set ddpg.tau did not change the training");
    assert!(improved(&["ddpg.tau=0.005"]) == default, "the fixture's own tau (the paper preset's) gave another policy");
    for (set, says) in [("ga.population=3", "takes only ddpg.* settings"), ("ddpg.tau=7", "ddpg.tau = 7"), ("ddpg.tua=0.1", "tua")] {
        let out = Command::new(bin("learn-offline")).arg(&f.recording).args(["--set", set]).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "--set {set}: {}", stderr(&out));
        assert!(stderr(&out).contains(says), "--set {set}: {}", stderr(&out));
    }
}

/// `learn-offline --held-out N`: the last N population episodes stay out of the replay,
/// and each is checked at every report point (0 and doubling to --fit-steps) with its own
/// recorded policy; the same command gives the same values; a check with nothing to check
/// or a --fit-steps without --held-out is refused as bad input.
#[test]
fn learn_offline_checks_the_critic_on_held_out_episodes() {
    let f = fixture();
    const HELD_OUT: usize = 3;
    let check = || {
        let out = Command::new(bin("learn-offline"))
            .arg(&f.recording)
            .args(["--policies", "0", "--held-out", &HELD_OUT.to_string(), "--fit-steps", "8", "--device", "cpu"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str::<Value>(l).unwrap()).collect::<Vec<_>>()
    };
    let lines = check();
    let episodes = GENERATIONS as u64 * POPULATION as u64;
    assert_eq!(lines[0]["episodes"], episodes - HELD_OUT as u64, "{}", lines[0]);
    assert_eq!(lines[0]["held_out"], HELD_OUT);
    assert_eq!(lines[0]["transitions"], (episodes - HELD_OUT as u64) * 500, "held-out episodes went into the replay");
    let checks: Vec<&Value> = lines.iter().filter(|l| l["event"] == "value_check").collect();
    let points = [0, 1, 2, 4, 8];
    assert_eq!(checks.len(), HELD_OUT * points.len());
    let mut policies = std::collections::BTreeSet::new();
    for (c, updates) in checks.iter().zip(points.iter().cycle()) {
        assert_eq!(c["updates"], *updates, "{c}");
        // The newest episodes: the last generation's.
        assert_eq!(c["generation"], GENERATIONS - 1, "{c}");
        let fit = &c["fit"];
        for key in ["mean_q", "mean_return", "rmse", "first_q", "first_return"] {
            assert!(fit[key].as_f64().is_some_and(f64::is_finite), "{key}: {c}");
        }
        policies.insert(c["policy_id"].as_u64().unwrap());
    }
    assert_eq!(policies.len(), HELD_OUT, "three episodes of three policies");
    let means: Vec<&Value> = lines.iter().filter(|l| l["event"] == "value_check_mean").collect();
    assert_eq!(means.iter().map(|m| m["updates"].as_u64().unwrap()).collect::<Vec<_>>(), points);
    assert!(means.iter().all(|m| m["episodes"] == HELD_OUT), "{means:?}");
    // Fitting moves the critic: the values at 8 updates are not those at 0.
    assert_ne!(checks[0]["fit"]["mean_q"], checks[4]["fit"]["mean_q"]);
    assert_eq!(lines.last().unwrap()["value_checked"], HELD_OUT);
    let fits = |lines: &[Value]| lines.iter().filter(|l| l["event"] == "value_check").map(|l| l["fit"].clone()).collect::<Vec<_>>();
    assert_eq!(fits(&check()), fits(&lines), "the same check twice gave other values");

    for (args, says) in [(&["--policies", "0"][..], "nothing to do"), (&["--fit-steps", "8"][..], "--held-out")] {
        let out = Command::new(bin("learn-offline")).arg(&f.recording).args(args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert!(stderr(&out).contains(says), "{args:?}: {}", stderr(&out));
    }
}

/// learn-offline --own-states trains each actor at its own recorded episode's states:
/// the same improvements end elsewhere than at the replay's batches, and again the same.
#[test]
fn learn_offline_trains_actors_at_their_own_states() {
    let f = fixture();
    let improve = |own: bool| {
        let mut cmd = Command::new(bin("learn-offline"));
        cmd.arg(&f.recording).args(["--policies", "2", "--steps", "3", "--device", "cpu"]);
        if own {
            cmd.arg("--own-states");
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        let lines: Vec<Value> = String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        let improved: Vec<Value> = lines.into_iter().filter(|l| l["event"] == "improve").collect();
        assert_eq!(improved.len(), 2, "{improved:?}");
        assert!(improved.iter().all(|l| l["actor_loss"].as_f64().is_some_and(f64::is_finite)), "{improved:?}");
        improved.iter().map(|l| l["param_change_l2"].as_f64().unwrap()).collect::<Vec<_>>()
    };
    let own = improve(true);
    assert_eq!(own, improve(true), "the same improvements twice moved the policies differently");
    assert_ne!(own, improve(false), "--own-states trained the actors as the replay's batches do");
}

#[test]
fn a_killed_recorder_leaves_a_recoverable_file() {
    let _serial = serial();
    let run = tempfile::tempdir().unwrap();
    init_run(run.path(), 13, UNTIL_STOPPED);
    // Short chunks, so that some have ended when the recorder dies.
    let recorder = start_recorder(run.path(), &["--chunk-seconds", "0.5"]);
    let sim = sim(run.path(), 0);
    let evolver = spawn("evolver", &["run"], run.path());
    let recording = run.path().join("recording.mcap");
    // Once the file holds a generation's slabs in finished chunks, kill -9 the recorder.
    let seen = wait_recorded_slabs(&recording, POPULATION as u64, TIMEOUT);
    kill(&recorder, libc::SIGKILL);
    wait_with_timeout(recorder, TIMEOUT);
    // The run goes on without its recorder, a whole generation more.
    let after_kill = metrics_of(run.path()).len();
    let metrics = wait_metrics(run.path(), "generation after the kill", TIMEOUT, |m| m.len() > after_kill + 1);
    kill(&evolver, libc::SIGTERM);
    assert_eq!(wait_with_timeout(evolver, TIMEOUT).status.code(), Some(130));
    wait_with_timeout(sim, TIMEOUT);
    cleanup(run.path());

    let out = replay(&[s(&recording), "--check"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report = last_json(&out);
    let bytes = std::fs::read(&recording).unwrap();
    assert_eq!(report["complete"], false, "{report}");
    assert!(report["slabs"].as_u64().unwrap() >= seen, "{report}");
    let episodes = metrics.last().unwrap()["episodes"].as_u64().unwrap();
    assert!(report["slabs"].as_u64().unwrap() < episodes, "{episodes} episodes ran, all recorded: the recorder outlived them? {report}");
    assert!(report["chunks"].as_u64().unwrap() >= 2, "{report}");
    assert_eq!(report["file_bytes"], bytes.len());
    // Recovered: exactly the whole records the file holds, by a walk of its framing.
    assert_eq!(report["recovered_bytes"].as_u64(), Some(mcap_whole_records_end(&bytes) as u64), "{report}");
    let text = stderr(&out);
    assert!(text.contains("not closed") && text.contains("recovered") && text.contains("lost"), "{text}");
    // The other tools read it as far as it goes, and say so.
    let dir = tempfile::tempdir().unwrap();
    let out = replay(&[s(&recording), "--report", "--out", s(dir.path())]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("was not closed"), "{}", stderr(&out));
    // Every recovered slab is there: counted, or left out as its generation's summary was not recorded.
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap()).unwrap();
    let (counted, unfinished) = (summary["episodes"].as_u64().unwrap(), summary["unfinished_episodes"].as_u64().unwrap());
    assert_eq!(counted + unfinished, report["slabs"].as_u64().unwrap(), "{summary}");
    assert!(String::from_utf8_lossy(&out.stdout).contains(&format!("episodes: {counted} recorded")));
}

/// One MCAP record: opcode, u64 length, body.
fn record(op: u8, body: &[u8]) -> Vec<u8> {
    let mut r = vec![op];
    r.extend_from_slice(&(body.len() as u64).to_le_bytes());
    r.extend_from_slice(body);
    r
}

fn string(s: &str) -> Vec<u8> {
    let mut v = (s.len() as u32).to_le_bytes().to_vec();
    v.extend_from_slice(s.as_bytes());
    v
}

/// A valid MCAP file with one channel of another program, written by hand from the spec.
fn foreign_mcap() -> Vec<u8> {
    const MAGIC: &[u8] = b"\x89MCAP0\r\n";
    let mut f = MAGIC.to_vec();
    f.extend(record(0x01, &[string("ros2"), string("hand-made")].concat()));
    let schema = [1u16.to_le_bytes().to_vec(), string("geometry_msgs/Pose"), string("ros2msg"), string("float64 x")].concat();
    f.extend(record(0x03, &schema));
    let channel = [1u16.to_le_bytes().to_vec(), 1u16.to_le_bytes().to_vec(), string("/pose"), string("cdr"), 0u32.to_le_bytes().to_vec()].concat();
    f.extend(record(0x04, &channel));
    f.extend(record(0x0f, &0u32.to_le_bytes()));
    // Footer: no summary section (summary start and summary offset start 0, CRC 0).
    f.extend(record(0x02, &[&0u64.to_le_bytes()[..], &0u64.to_le_bytes(), &0u32.to_le_bytes()].concat()));
    f.extend_from_slice(MAGIC);
    f
}

#[test]
fn files_that_are_not_nsrl_recordings_get_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let text_file = dir.path().join("metrics.jsonl");
    std::fs::write(&text_file, "{\"generation\": 0}\n").unwrap();
    let out = replay(&[s(&text_file), "--check"]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(err.contains("metrics.jsonl") && err.contains("not an MCAP file"), "{err}");
    assert_eq!(err.lines().count(), 1, "one line: {err}");

    let foreign = dir.path().join("pose.mcap");
    std::fs::write(&foreign, foreign_mcap()).unwrap();
    for args in [vec!["--check"], vec!["--report", "--out", s(dir.path())]] {
        let out = replay(&[&[s(&foreign)], args.as_slice()].concat());
        assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
        let err = stderr(&out);
        assert!(err.contains("pose.mcap") && err.contains("geometry_msgs/Pose") && err.contains("ros2msg") && err.contains("/nsrl/slabs"), "{err}");
    }
    let out = Command::new(bin("learn-offline")).arg(&foreign).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("geometry_msgs/Pose"), "{}", stderr(&out));

    // The launcher refuses what it cannot do before starting anything.
    let out = launch("replay.sh").arg(&foreign).arg("--fly").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("unknown mode '--fly'"), "{}", stderr(&out));
}

#[test]
fn report_on_a_resumed_run_reads_all_its_recordings_each_episode_once() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let generations = 4;
    init_run(dir.path(), 13, generations);
    let recorder = start_recorder(dir.path(), &[]);
    let sim0 = sim(dir.path(), 0);
    let evolver = spawn("evolver", &["run"], dir.path());
    let metrics = dir.path().join("metrics.jsonl");
    wait_metrics(dir.path(), "two generations", TIMEOUT, |m| m.len() >= 2);
    kill(&evolver, libc::SIGTERM);
    assert_eq!(wait_with_timeout(evolver, TIMEOUT).status.code(), Some(130));
    wait_with_timeout(sim0, TIMEOUT);
    wait_with_timeout(recorder, TIMEOUT);
    let checkpoint: Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("checkpoint.json")).unwrap()).unwrap();
    let resumed_at = checkpoint["generation"].as_u64().unwrap() as usize;
    // The stopped run's report counts what its metrics.jsonl counts: not the episodes
    // of the generation it was stopped in.
    let stopped_dir = tempfile::tempdir().unwrap();
    let out = replay(&[s(dir.path()), "--report", "--out", s(stopped_dir.path())]);
    assert!(out.status.success(), "{}", stderr(&out));
    let stopped: Value = serde_json::from_str(&std::fs::read_to_string(stopped_dir.path().join("report.json")).unwrap()).unwrap();
    let last: Value = serde_json::from_str(std::fs::read_to_string(&metrics).unwrap().lines().last().unwrap()).unwrap();
    assert_eq!(stopped["episodes"], last["episodes"], "{stopped}");
    assert_eq!(stopped["generations"].as_u64(), Some(resumed_at as u64), "{stopped}");

    // The resumed run records into recording-1.mcap and re-runs the generation it was stopped in.
    let recorder = start_recorder(dir.path(), &[]);
    let sim0 = sim(dir.path(), 0);
    let out = wait_with_timeout(spawn("evolver", &["run", "--resume"], dir.path()), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    wait_with_timeout(sim0, TIMEOUT);
    wait_with_timeout(recorder, TIMEOUT);
    cleanup(dir.path());
    assert!(dir.path().join("recording-1.mcap").exists());

    let out_dir = tempfile::tempdir().unwrap();
    let out = replay(&[s(dir.path()), "--report", "--out", s(out_dir.path())]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report: Value = serde_json::from_str(&std::fs::read_to_string(out_dir.path().join("report.json")).unwrap()).unwrap();
    assert_eq!(report["recordings"].as_array().unwrap().len(), 2, "{report}");
    // Exactly the run's episodes, as metrics.jsonl counts them.
    let last: Value = serde_json::from_str(std::fs::read_to_string(&metrics).unwrap().lines().last().unwrap()).unwrap();
    assert_eq!(report["episodes"], last["episodes"], "{report}");
    assert_eq!(report["episodes"], generations as usize * POPULATION, "{report}");
    assert_eq!(report["generations"], generations, "{report}");
    assert_eq!(report["summaries"], generations, "{report}");

    // The later recording holds the summaries from the checkpoint on, each once, as
    // metrics.jsonl has them: the earlier ones are in recording.mcap.
    let later = export(&dir.path().join("recording-1.mcap"), &out_dir.path().join("export-1"));
    let lines: Vec<String> = std::fs::read_to_string(&metrics).unwrap().lines().map(str::to_string).collect();
    let recorded: Vec<&str> = later.summaries.lines().collect();
    assert_eq!(recorded, lines[resumed_at..], "resumed at generation {resumed_at}");
}

/// A recording of `good` finite population slabs of ant-maze and, last, one whose
/// observation 3 is NaN, as a broken sim would publish it.
fn recording_with_a_bad_slab_last(path: &Path, good: u64) {
    use shared::recording::{RecordingWriter, RunInfo, WriterOptions};
    use shared::slab::{env_code, JobKind, TrajectorySlab};
    let info = RunInfo { run_id: "0000bad0".into(), env: "ant-maze".into(), algo: "ns-ga".into(), ..RunInfo::default() };
    let mut w = RecordingWriter::create(path, &info, WriterOptions::default()).unwrap();
    for i in 0..=good {
        let mut slab: Box<TrajectorySlab> = bytemuck::zeroed_box();
        slab.header.job_id = i;
        slab.header.job_kind = JobKind::Population as u32;
        slab.header.env = env_code(shared::env::EnvName::AntMaze);
        slab.header.steps = 500;
        if i == good {
            slab.obs[3][0] = f32::NAN;
        }
        w.write_slab(&slab, i).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn the_recorder_refuses_bad_slabs_and_records_the_rest() {
    const GOOD: u64 = 3;
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let crafted = dir.path().join("bad-slab.mcap");
    recording_with_a_bad_slab_last(&crafted, GOOD);
    let live = dir.path().join("live");
    init_run(&live, 5, GENERATIONS);
    let log = dir.path().join("recorder.log");
    let recorder = Command::new(bin("recorder"))
        .arg("--run-dir")
        .arg(&live)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .start();
    wait_for_text(&log, "recording run", TIMEOUT);
    // The replay tool publishes what the file holds, the bad slab too.
    let out = replay(&[s(&crafted), "--republish", "--pace", "max", "--run-dir", s(&live)]);
    assert!(out.status.success(), "republish: {}", stderr(&out));
    assert_eq!(last_json(&out)["republished"], GOOD + 1);
    // Slabs of one publisher arrive in order: once the last one is refused, all are in.
    let said = wait_for_text(&log, "refused a slab", TIMEOUT);
    assert!(said.lines().any(|l| l.contains("from tool") && l.contains("observation 3 is not finite")), "{said}");
    kill(&recorder, libc::SIGTERM);
    let out = wait_with_timeout(recorder, TIMEOUT);
    assert!(out.status.success(), "{}", std::fs::read_to_string(&log).unwrap());
    let report = last_json(&out);
    assert_eq!((report["slabs"].as_u64(), report["bad_slabs"].as_u64(), report["bad_members"].as_u64()), (Some(GOOD), Some(1), Some(0)), "{report}");
    assert!(std::fs::read_to_string(&log).unwrap().contains("refused 1 bad slabs and 0 bad population members"));
    let check = last_json(&replay(&[s(&live.join("recording.mcap")), "--check"]));
    assert_eq!(check["slabs"].as_u64(), Some(GOOD), "{check}");
    cleanup(&live);
}

#[test]
fn bc_spread_separates_reset_noise_from_mutation() {
    let f = fixture();
    let spread = |extra: &[&str]| -> Output {
        let mut cmd = Command::new(bin("sim-pool"));
        cmd.args(["bc-spread", "--run-dir", s(&f.dir), "--policies", "3", "--resets", "2", "--mutants", "1"]).args(extra);
        cmd.output().unwrap()
    };
    let unchanged = spread(&["--mutation-std", "0"]);
    assert!(unchanged.status.success(), "{}", stderr(&unchanged));
    let m = last_json(&unchanged);
    assert_eq!(m["generation"], GENERATIONS - 1, "the last recorded population by default: {m}");
    assert_eq!((m["policies"].as_u64(), m["resets"].as_u64(), m["mutants"].as_u64()), (Some(3), Some(2), Some(1)));
    // A mutation that changes nothing, rolled out under its parent's reset draw, is
    // its parent: the same episode, the same BC.
    assert_eq!(m["mutant_spread"], 0.0, "{m}");
    // Another reset draw moves a policy's BC: the env's noise is real.
    assert!(m["reset_spread"].as_f64().unwrap() > 0.0, "{m}");
    assert_eq!(last_json(&spread(&["--mutation-std", "0"])), m, "a fixed seed gives the same figures");
    let mutated = last_json(&spread(&["--generation", "0"]));
    assert_eq!(mutated["generation"], 0);
    assert_eq!(mutated["mutation"]["kind"], "additive", "the run's own (paper) mutation: {mutated}");
    assert!(mutated["mutant_spread"].as_f64().unwrap() > 0.0, "{mutated}");

    let out = spread(&["--generation", "7"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("generation 7's population"), "{}", stderr(&out));
    let out = spread(&["--resets", "1"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    // The same range as the config's mutation scale.
    let out = spread(&["--mutation-std", "11"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--mutation-std = 11.0 is out of range: [0, 10]"), "{}", stderr(&out));
}
