#!/usr/bin/env bash
# End-to-end env steps/s of the service on this host: `skild launch --local` with 1, 2 and 4
# actors (iceoryx2) next to `skild train --local` on the same config and budget, in one run so
# the ratios hold on a noisy machine. Wall time includes process start-up and shutdown.
#
#   deploy/bench-e2e.sh [STEPS] [CONFIG] [GRAPHS]
#   deploy/bench-e2e.sh 20000 configs/laptop.toml ground-truth
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
steps="${1:-6000}"
config="${2:-$root/tests/configs/tiny.toml}"
graphs="${3:-ground-truth}"
bin="${SKILD_BINARY:-$root/target/release/skild}"
[[ -x "$bin" ]] || (cd "$root" && cargo build --release --locked --bin skild)
scratch="$(mktemp -d "${TMPDIR:-/tmp}/skild-bench-e2e.XXXXXX")"
trap 'rm -rf "$scratch"' EXIT
common=(--env installing_printer --graphs "$graphs" --steps "$steps" --seed 0 --config "$config")

run() { # name, command...
  local name="$1"; shift
  local t0 t1
  t0=$(date +%s.%N)
  "$@" > "$scratch/$name.log" 2>&1 || { echo "$name failed:"; tail -20 "$scratch/$name.log"; exit 1; }
  t1=$(date +%s.%N)
  local done
  done=$(grep -oE '(finished at |"env_steps": )[0-9]+' "$scratch/$name.log" | grep -oE '[0-9]+$' | tail -1)
  awk -v n="$name" -v s="$done" -v a="$t0" -v b="$t1" \
    'BEGIN { printf "%-26s %8d env steps %8.1f s %9.1f env steps/s\n", n, s, b - a, s / (b - a) }'
}

echo "installing_printer, $graphs graphs, $steps env steps, config $config"
run "train --local" "$bin" train --local "${common[@]}" --no-bar --run-dir "$scratch/local"
for n in 1 2 4; do
  run "launch --local --actors $n" "$bin" launch --local --actors "$n" "${common[@]}" --run-dir "$scratch/launch-$n"
done
