#!/usr/bin/env bash
# Build the image from this checkout and run the compose deployment in the foreground;
# exits with the learner's code when it has trained SKILD_STEPS env steps (Ctrl-C stops all).
#
#   SKILD_ENV=cleaning_car SKILD_STEPS=200000 deploy/up.sh
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
"$here/build-image.sh" "${SKILD_BINARY:-$here/../target/release/skild}" "${SKILD_IMAGE:-skild:latest}"
mkdir -p "${SKILD_RUNS:-/tmp/skild-runs/compose}"
if docker compose version >/dev/null 2>&1; then compose=(docker compose); else compose=(docker-compose); fi
exec "${compose[@]}" -f "$here/compose.yaml" up --abort-on-container-exit --exit-code-from learner
