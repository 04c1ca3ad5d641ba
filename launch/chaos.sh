#!/usr/bin/env bash
# A chaos soak: an NS-GA run and an NS-RL run (one learner), each beside an
# undisturbed twin of the same seed, while faults are injected into the disturbed
# one: kill -9 of a random sim every few seconds and its restart (half of the time
# under the same id), kill -9 of the learner once and its restart, a SIGSTOP of the
# evolver for longer than the peer timeout, and kill -9 of the evolver once and its
# resume. The verdict: each disturbed run's archive.csv and its episode and env-step
# counts equal its twin's byte for byte, and nothing of either is left in /dev/shm
# or in the iceoryx2 root.
# Braced, as run.sh is: bash reads it whole before running it, so a checkout
# updated under it cannot change what it does halfway.
{
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bin="$root/target/release"

usage() {
  cat <<'USAGE'
usage: launch/chaos.sh [options]

options:
  --minutes M        rough length of the soak, half for the NS-GA pair and half
                     for the NS-RL pair (default 30): it sets the default
                     --generations
  --fault-every S    seconds between two sim kills (default 20)
  --generations G    generations of each run (default: one per 6 s of its share
                     of --minutes, about a generation's time at the default
                     population on 2 cores). The faults follow the disturbed
                     run's progress, so every kind is injected whatever the
                     machine's speed: the learner kill at a quarter of G, the
                     evolver SIGSTOP at half, its kill -9 at three quarters, sim
                     kills until nine tenths
  --env ENV          ant-maze (default), ant-push or ant-fall
  --seed S           seed of every run (default 1)
  --sims N           sims per run (default 2)
  --algos A,B        which pairs to run (default ns-ga,ns-rl)
  --out DIR          where the four run directories go (default: a new temp dir)
  --set KEY=VALUE    config override for every run (repeatable), e.g. a small
                     --set ga.population=8 for a quick soak
  -h, --help         this text

Prints one line per fault and a JSON verdict at the end; exit 0 when every
disturbed run equals its twin and nothing is left behind, 1 otherwise.
USAGE
}

die() { printf 'chaos.sh: %s (see launch/chaos.sh --help)\n' "$*" >&2; exit 2; }
is_count() { [[ "$1" =~ ^[0-9]+$ ]]; }
is_number() { [[ "$1" =~ ^[0-9]+([.][0-9]+)?$ ]]; }
say() { printf 'chaos: %s\n' "$*" >&2; }

minutes=30 fault_every=20 generations= env_name=ant-maze seed=1 sims=2 algos=ns-ga,ns-rl out=
overrides=()
while [ $# -gt 0 ]; do
  opt=$1
  case "$opt" in
    -h|--help) usage; exit 0 ;;
    --minutes|--fault-every|--generations|--env|--seed|--sims|--algos|--out|--set)
      [ $# -ge 2 ] || die "$opt needs a value"
      val=$2; shift 2 ;;
    *) die "unknown option '$opt'" ;;
  esac
  case "$opt" in
    --minutes) is_number "$val" && [ "$(awk -v m="$val" 'BEGIN { print (m > 0) }')" = 1 ] || die "--minutes must be a number > 0, got '$val'"; minutes=$val ;;
    --fault-every) is_count "$val" && [ "$val" -ge 1 ] || die "--fault-every must be a whole number of seconds >= 1, got '$val'"; fault_every=$val ;;
    --generations) is_count "$val" && [ "$val" -ge 1 ] || die "--generations must be a whole number >= 1, got '$val'"; generations=$val ;;
    --env) case "$val" in ant-maze|ant-push|ant-fall) env_name=$val ;; *) die "unknown env '$val'; valid choices: ant-maze, ant-push, ant-fall" ;; esac ;;
    --seed) is_count "$val" || die "--seed must be a whole number >= 0, got '$val'"; seed=$val ;;
    --sims) is_count "$val" && [ "$val" -ge 1 ] && [ "$val" -le 8 ] || die "--sims must be a whole number in 1..=8, got '$val'"; sims=$val ;;
    --algos)
      for a in ${val//,/ }; do case "$a" in ns-ga|ns-rl) ;; *) die "unknown algo '$a' in --algos; valid choices: ns-ga, ns-rl" ;; esac; done
      algos=$val ;;
    --out) out=$val ;;
    --set) overrides+=(--set "$val") ;;
  esac
done
read -r -a pairs <<<"${algos//,/ }"
# Each pair gets its share of the soak's minutes.
share=$(awk -v m="$minutes" -v n="${#pairs[@]}" 'BEGIN { printf "%d", m * 60 / n }')
# A generation of the default population takes 6-9 s here with the twin beside it.
[ -n "$generations" ] || generations=$(( share / 6 + 10 ))
# A fault at each of a quarter, a half and three quarters of the run, with sim kills
# between them: under 8 generations two would fall on one.
[ "$generations" -ge 8 ] || die "--generations $generations is too few for every kind of fault: give 8 or more (or more --minutes)"

[ "${NSRL_SKIP_SETUP:-0}" = 1 ] || "$root/launch/setup.sh"
if [ -z "$out" ]; then out=$(mktemp -d "${TMPDIR:-/tmp}/nsrl-chaos.XXXXXX"); fi
mkdir -p "$out"
out=$(cd "$out" && pwd)
say "run directories in $out; $generations generations per run, a sim killed every $fault_every s"

# The iceoryx2 root and shm prefix a run directory names.
iox_root() { sed -n 's/^root-path = "\(.*\)"$/\1/p' "$1/iceoryx2.toml"; }
iox_prefix() { sed -n 's/^prefix = "\(.*\)"$/\1/p' "$1/iceoryx2.toml"; }
config_value() { sed -n "s/^$2 = \\(.*\\)\$/\\1/p" "$1/config.toml" | head -n 1; }

# Every process this script started, so that a failure or Ctrl-C ends them all.
all_pids=()
on_exit() {
  kill -KILL "${all_pids[@]}" 2>/dev/null || true
  wait 2>/dev/null || true
}
trap on_exit EXIT
trap 'say "interrupted"; exit 130' INT TERM HUP

# A run's processes, by role; sims by id.
declare -A sim_pid
learner_pid= recorder_pid= evolver_pid=

start_sim() { # RUN_DIR ID
  "$bin/sim-pool" serve --run-dir "$1" --sim-id "$2" >>"$1/logs/sim-$2.log" 2>&1 &
  sim_pid[$2]=$!; all_pids+=($!)
}
start_learner() { # RUN_DIR
  "$bin/learner" serve --run-dir "$1" --learner-id 0 --device cpu >>"$1/logs/learner-0.log" 2>&1 &
  learner_pid=$!; all_pids+=($!)
}
start_recorder() { # RUN_DIR
  "$bin/recorder" --run-dir "$1" >>"$1/logs/recorder.log" 2>&1 &
  recorder_pid=$!; all_pids+=($!)
}
start_evolver() { # RUN_DIR ALGO [--resume]
  local expect=(--expect-recorder --expect-learners "$([ "$2" = ns-rl ] && echo 1 || echo 0)")
  "$bin/evolver" run --run-dir "$1" ${3:+"$3"} "${expect[@]}" >>"$1/result.json" 2>>"$1/logs/evolver.log" &
  evolver_pid=$!; all_pids+=($!)
}

# Starts one run's processes (init, sims, learner, recorder, evolver); sets the pids.
start_run() { # RUN_DIR ALGO
  "$bin/evolver" init --run-dir "$1" --env "$env_name" --algo "$2" --seed "$seed" --generations "$generations" \
    --no-stop-at-goal ${overrides[@]+"${overrides[@]}"} >/dev/null
  mkdir -p "$1/logs"
  sim_pid=()
  local i
  for ((i = 0; i < sims; i++)); do start_sim "$1" "$i"; done
  learner_pid=
  [ "$2" = ns-rl ] && start_learner "$1"
  start_recorder "$1"
  start_evolver "$1" "$2"
}

# After the evolver's death its workers leave (they see its process gone); the run
# is resumed as `run.sh --resume` would: the same sims, the learner, a recorder and
# the evolver from its last checkpoint.
resume_run() { # RUN_DIR ALGO
  local id pid
  for pid in "${sim_pid[@]}" $learner_pid $recorder_pid; do
    kill -TERM "$pid" 2>/dev/null || true
    wait "$pid" 2>/dev/null || true
  done
  local ids=("${!sim_pid[@]}")
  sim_pid=()
  for id in "${ids[@]}"; do start_sim "$1" "$id"; done
  [ "$2" = ns-rl ] && start_learner "$1"
  start_recorder "$1"
  start_evolver "$1" "$2" --resume
}

generations_done() { [ -f "$1/metrics.jsonl" ] && wc -l <"$1/metrics.jsonl" || echo 0; }

# A sim id in 0..max_sims that no live sim of the run holds, other than AVOID.
free_sim_id() { # MAX AVOID
  local id
  for ((id = 0; id < $1; id++)); do
    [ "$id" = "$2" ] && continue
    [ -n "${sim_pid[$id]:-}" ] && continue
    echo "$id"; return
  done
  echo "$2"
}

faults=0 sim_kills=0 same_id=0 learner_kills=0 evolver_stops=0 evolver_kills=0
verdicts=()
ok=1

soak_pair() { # ALGO
  local algo=$1 twin="$out/$1-undisturbed" run="$out/$1-disturbed"
  [ -e "$run" ] && die "$run exists already: pick a new --out"
  say "$algo: starting the undisturbed twin and the disturbed run, $generations generations"
  start_run "$twin" "$algo"
  local twin_evolver=$evolver_pid
  start_run "$run" "$algo"
  local peer_timeout_ms max_sims
  peer_timeout_ms=$(config_value "$run" peer_timeout_ms)
  max_sims=$(config_value "$run" max_sims)
  local stop_s=$(( peer_timeout_ms / 1000 + 2 ))
  local next_sim_kill=$((SECONDS + fault_every)) done_gens
  # Faults at the disturbed run's generations (see --generations).
  local learner_at=$((generations / 4)) stop_at=$((generations / 2)) kill_at=$((3 * generations / 4)) faults_end=$((9 * generations / 10))
  local learner_done=0 stop_done=0 kill_done=0
  [ "$algo" = ns-rl ] || learner_done=1
  while done_gens=$(generations_done "$run") && [ "$done_gens" -lt "$faults_end" ] && kill -0 "$evolver_pid" 2>/dev/null; do
    if [ $SECONDS -ge $next_sim_kill ] && [ ${#sim_pid[@]} -gt 0 ]; then
      local ids=("${!sim_pid[@]}") victim new_id
      victim=${ids[RANDOM % ${#ids[@]}]}
      kill -KILL "${sim_pid[$victim]}" 2>/dev/null || true
      wait "${sim_pid[$victim]}" 2>/dev/null || true
      unset "sim_pid[$victim]"
      if (( RANDOM % 2 )); then new_id=$victim; same_id=$((same_id + 1)); else new_id=$(free_sim_id "$max_sims" "$victim"); fi
      start_sim "$run" "$new_id"
      say "$algo: kill -9 sim $victim, restarted as sim $new_id (generation $(generations_done "$run"))"
      sim_kills=$((sim_kills + 1)); faults=$((faults + 1))
      next_sim_kill=$((SECONDS + fault_every))
    fi
    if [ "$learner_done" = 0 ] && [ "$done_gens" -ge $learner_at ]; then
      kill -KILL "$learner_pid" 2>/dev/null || true
      wait "$learner_pid" 2>/dev/null || true
      start_learner "$run"
      say "$algo: kill -9 the learner, restarted (generation $(generations_done "$run"))"
      learner_done=1; learner_kills=$((learner_kills + 1)); faults=$((faults + 1))
    fi
    if [ "$stop_done" = 0 ] && [ "$done_gens" -ge $stop_at ]; then
      kill -STOP "$evolver_pid"
      say "$algo: SIGSTOP the evolver for $stop_s s (peer timeout $peer_timeout_ms ms)"
      sleep "$stop_s"
      kill -CONT "$evolver_pid"
      stop_done=1; evolver_stops=$((evolver_stops + 1)); faults=$((faults + 1))
    fi
    if [ "$kill_done" = 0 ] && [ "$done_gens" -ge $kill_at ]; then
      kill -KILL "$evolver_pid" 2>/dev/null || true
      wait "$evolver_pid" 2>/dev/null || true
      say "$algo: kill -9 the evolver at generation $(generations_done "$run"), resuming the run"
      resume_run "$run" "$algo"
      kill_done=1; evolver_kills=$((evolver_kills + 1)); faults=$((faults + 1))
    fi
    sleep 0.5
  done
  [ $((learner_done + stop_done + kill_done)) = 3 ] || say "$algo: the run ended at generation $(generations_done "$run") before every kind of fault was injected"
  say "$algo: faults over, waiting for both runs to finish"
  local rc=0 twin_rc=0
  wait "$evolver_pid" || rc=$?
  wait "$twin_evolver" || twin_rc=$?
  # The workers leave on the evolver's Finished; give them a moment, then end them.
  sleep 2
  kill -TERM "${all_pids[@]}" 2>/dev/null || true
  wait 2>/dev/null || true
  all_pids=()
  local same=1 leftovers=0 d
  [ "$rc" = 0 ] && [ "$twin_rc" = 0 ] || same=0
  cmp -s "$run/archive.csv" "$twin/archive.csv" || same=0
  last_counts() { tail -n 1 "$1/metrics.jsonl" | grep -o '"\(generation\|episodes\|env_steps\)":[0-9]*' | tr '\n' ' '; }
  [ "$(last_counts "$run")" = "$(last_counts "$twin")" ] || same=0
  for d in "$run" "$twin"; do
    "$bin/evolver" cleanup --run-dir "$d" 2>>"$d/logs/cleanup.log" || true
    local prefix root_dir n
    prefix=$(iox_prefix "$d"); root_dir=$(iox_root "$d")
    n=$(find /dev/shm -maxdepth 1 -name "${prefix}*" 2>/dev/null | wc -l)
    [ -e "$root_dir" ] && n=$((n + 1))
    leftovers=$((leftovers + n))
  done
  [ "$same" = 1 ] && [ "$leftovers" = 0 ] || ok=0
  say "$algo: evolver exits $rc (twin $twin_rc); equal to the twin: $([ "$same" = 1 ] && echo yes || echo NO); leftovers: $leftovers"
  verdicts+=("{\"algo\":\"$algo\",\"generations\":$(generations_done "$run"),\"equal\":$([ "$same" = 1 ] && echo true || echo false),\"leftovers\":$leftovers,\"evolver_exit\":$rc}")
}

for algo in "${pairs[@]}"; do soak_pair "$algo"; done
printf '{"verdict":"%s","faults":%d,"sim_kills":%d,"same_id_restarts":%d,"learner_kills":%d,"evolver_stops":%d,"evolver_kills":%d,"runs":[%s],"out":"%s"}\n' \
  "$([ "$ok" = 1 ] && echo pass || echo FAIL)" "$faults" "$sim_kills" "$same_id" "$learner_kills" "$evolver_stops" "$evolver_kills" \
  "$(IFS=,; echo "${verdicts[*]}")" "$out"
[ "$ok" = 1 ]
}
