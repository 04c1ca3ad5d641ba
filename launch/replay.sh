#!/usr/bin/env bash
# Use a run's recording (RUN_DIR/recording.mcap, written by the recorder that
# launch/run.sh starts): report on it, show it in Foxglove, train a learner from it,
# or publish it into a live run. The work is done by target/release/replay,
# sim-pool (scene) and learn-offline.
# Braced, as run.sh is: bash reads it whole before running it, so a checkout
# updated under it cannot change what it does halfway.
{
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bin="$root/target/release"

usage() {
  cat <<'USAGE'
usage: launch/replay.sh RECORDING MODE [options]

RECORDING              an nsrl recording, e.g. runs/RUN/recording.mcap (one a killed
                       recorder left is read up to its last finished chunk); for
                       --report and --foxglove also a run directory: all its
                       recordings as one run (a resumed run has recording.mcap,
                       recording-1.mcap, ...)

modes:
  --report [--out DIR]   print a summary (episodes, generations, best goal distance,
                         first success) and write PNGs: the archive's BCs over the maze
                         at 20/40/60/80/100% of the generations (the paper's Figs. 6-8)
                         and the k policies' novelty before/after improvement (Fig. 4,
                         NS-RL runs only). Each job's episode counts once, as in
                         metrics.jsonl. DIR defaults to a `report` folder beside
                         RECORDING (inside a run directory); report.json there holds
                         the summary.
  --foxglove OUT.mcap [--preview PNG]
                         write the run as a Foxglove scene that the Foxglove app opens
                         with no extension (Foxglove's own schemas): the maze, every
                         episode's torso path coloured by origin (blue population, red
                         improved by RL), each generation's best episode as the whole
                         ant (MuJoCo's forward kinematics of the recorded qpos), and
                         the generation summaries for Plot panels. Generation g plays
                         from g x 60 s, its best episode in real time. Open OUT.mcap
                         in Foxglove with docs/foxglove-layout.json. --preview also
                         draws a top-down PNG of the last generation from OUT.mcap.
  --to-learner [...]     train NS-RL's DDPG learner from the recorded episodes and
                         improve policies towards a goal; prints JSON lines. Options:
                         --goal X,Y --policies N --steps M --preset P --max-episodes N
                         --seed S --save DIR --device auto|cpu|cuda --threads N
                         --set ddpg.KEY=VALUE (repeatable); --held-out N
                         [--fit-steps S] checks the critic's Q against the returns
                         of the last N population episodes, kept out of the replay;
                         --warmup-steps W trains the critic W updates first;
                         --own-states trains each actor at its own episode's states
                         (see target/release/learn-offline --help)
  --republish --run-dir DIR [--pace recorded|max]
                         publish the recorded episodes into the live run of DIR (a run
                         that is going on, of the same env; not the recorded run itself)
                         as that run's "replayed" slabs: its learners add them to their
                         replay, its recorder records them, its evolver counts them
                         (replayed_slabs in metrics.jsonl) and never takes them for
                         results. recorded (default) keeps the recorded gaps between
                         slabs; max sends as fast as possible (slow consumers lose the
                         oldest).
  --check                how much of the file is readable, as one JSON line
  --export DIR           the messages as plain files: slabs.bin (+ slabs.layout.json),
                         summaries.jsonl, populations.bin (+ populations.layout.json)
  -h, --help             this text
USAGE
}

die() { printf 'replay.sh: %s (see launch/replay.sh --help)\n' "$*" >&2; exit 2; }

[ $# -ge 1 ] || { usage >&2; exit 2; }
case "$1" in -h|--help) usage; exit 0 ;; esac
recording=$1; shift
case "$recording" in -*) die "the first argument must be the recording, got '$recording'" ;; esac
# A run directory stands for all its recordings (--report and --foxglove read them as one run).
[ -f "$recording" ] || { [ -d "$recording" ] && { [ "${1:-}" = --report ] || [ "${1:-}" = --foxglove ]; }; } \
  || die "no recording at '$recording' (a run directory is taken by --report and --foxglove only)"
[ $# -ge 1 ] || die "say what to do: --report, --foxglove, --to-learner, --republish, --check or --export"

need() {
  [ -x "$bin/$1" ] || die "$bin/$1 is not built: run launch/setup.sh (or cargo build --release --workspace --bins)"
}

case "$1" in
  --foxglove)
    shift
    [ $# -ge 1 ] && [ -n "$1" ] && case "$1" in -*) false ;; esac || die "--foxglove needs the scene file to write, e.g. --foxglove run.mcap"
    out=$1; shift
    preview=()
    while [ $# -gt 0 ]; do
      case "$1" in
        --preview) [ $# -ge 2 ] || die "--preview needs a PNG file"; preview=(--preview "$2"); shift 2 ;;
        *) die "unknown option '$1' for --foxglove (it takes --preview PNG)" ;;
      esac
    done
    need sim-pool
    exec "$bin/sim-pool" scene --recording "$recording" --out "$out" "${preview[@]}" ;;
  --to-learner)
    shift
    need learn-offline
    exec "$bin/learn-offline" "$recording" "$@" ;;
  --report|--republish|--check|--export)
    need replay
    exec "$bin/replay" "$recording" "$@" ;;
  -h|--help) usage; exit 0 ;;
  *) die "unknown mode '$1'; valid modes: --report, --foxglove, --to-learner, --republish, --check, --export" ;;
esac
}
