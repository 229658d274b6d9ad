#!/usr/bin/env bash
# The learner's update rate while actors disconnect and reconnect. `skild launch --local` runs
# 2 actors. Once training is under way, actor-1 is killed with SIGKILL every PERIOD seconds,
# ROUNDS times, and launch restarts it each time. With KILL=0 nothing is killed: the control
# run, for the drift of the update rate over the same minutes. The learner's stats are polled
# twice a second (an actor counts as connected while its last batch is under 3 s old). The
# script prints gradient steps/s and env steps/s in three windows:
#   - before the first round;
#   - polls where fewer than 2 actors were connected;
#   - polls after the first round where both were connected.
#
#   deploy/bench-churn.sh [ROUNDS] [PERIOD_S] [KILL] [CONFIG] [GRAPHS]
#   deploy/bench-churn.sh 3 20 1 configs/bench-service.toml ground-truth
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
rounds="${1:-3}"
period="${2:-20}"
kill_actor="${3:-1}"
config="${4:-$root/configs/bench-service.toml}"
graphs="${5:-ground-truth}"
bin="${SKILD_BINARY:-$root/target/release/skild}"
[[ -x "$bin" ]] || (cd "$root" && cargo build --release --locked --bin skild)
scratch="$(mktemp -d "${TMPDIR:-/tmp}/skild-bench-churn.XXXXXX")"
launch_pid=""
cleanup() {
  local rc=$?
  if [[ -n "$launch_pid" ]]; then kill -INT "$launch_pid" 2>/dev/null; wait "$launch_pid" 2>/dev/null || true; fi
  rm -rf "$scratch"
  exit "$rc"
}
trap cleanup EXIT

"$bin" launch --local --actors 2 --env installing_printer --graphs "$graphs" --steps 100000000 \
  --seed 0 --config "$config" --actor-restarts "$rounds" --run-dir "$scratch/run" \
  > "$scratch/launch.out" 2> "$scratch/launch.err" &
launch_pid=$!

for _ in $(seq 100); do grep -q '^learner stats' "$scratch/launch.out" 2>/dev/null && break; sleep 0.2; done
addr=$(grep -oE '^learner stats [0-9.:]+' "$scratch/launch.out" | awk '{print $3}')
[[ -n "$addr" ]] || { echo "launch did not start:"; cat "$scratch/launch.err"; exit 1; }

# One line per poll: time, summed gradient steps, env steps, actors connected.
cat > "$scratch/poll.py" <<'PY'
import json, sys, time
s = json.load(sys.stdin)
print("%.3f %d %d %d" % (time.time(), sum(s["updates"].values()), s["env_steps"], s["actors_connected"]))
PY
poll() {
  "$bin" stats --addr "$addr" --json 2>/dev/null | python3 "$scratch/poll.py" >> "$scratch/polls.txt" 2>/dev/null || true
}
sample_for() { # seconds
  local end=$((SECONDS + $1))
  while ((SECONDS < end)); do poll; sleep 0.5; done
}

# Wait until gradient steps move (past pre-fill and warm-ups).
for _ in $(seq 300); do
  poll
  [[ -s "$scratch/polls.txt" ]] && (($(tail -1 "$scratch/polls.txt" | awk '{print $2}') > 0)) && break
  sleep 1
done
sample_for 10 # the skills phase settles in (not measured)
measure_from=$(date +%s.%N)
sample_for "$period"
first_round=$(date +%s.%N)
for k in $(seq "$rounds"); do
  if [[ "$kill_actor" == 1 ]]; then
    pid=$(grep -oE '^actor-1 pid [0-9]+' "$scratch/launch.out" | tail -1 | awk '{print $3}')
    kill -KILL "$pid"
    echo "round $k: killed actor-1 (pid $pid)"
  fi
  sample_for "$period"
done
restarts=$(grep -c 'actor-1 died' "$scratch/launch.err" || true)

python3 - "$scratch/polls.txt" "$first_round" "$restarts" "$measure_from" <<'EOF'
import sys
rows = [tuple(float(x) for x in l.split()) for l in open(sys.argv[1]) if l.strip()]
first_round, restarts, measure_from = float(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
rows = [r for r in rows if r[0] >= measure_from]
win = {"before the first round": [], "fewer than 2 actors": [], "after, both connected": []}
for a, b in zip(rows, rows[1:]):
    dt = b[0] - a[0]
    key = ("before the first round" if b[0] <= first_round
           else "fewer than 2 actors" if min(a[3], b[3]) < 2 else "after, both connected")
    win[key].append((dt, b[1] - a[1], b[2] - a[2]))
print(f"actor-1 restarted {restarts} times by launch")
base = None
for k, xs in win.items():
    t = sum(x[0] for x in xs)
    if t == 0:
        print(f"{k:24} no polls"); continue
    ups, env = sum(x[1] for x in xs) / t, sum(x[2] for x in xs) / t
    base = base or ups
    print(f"{k:24} {t:6.1f} s  {ups:8.1f} gradient steps/s ({ups / base:4.2f}x)  {env:8.1f} env steps/s")
EOF
