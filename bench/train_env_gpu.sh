#!/usr/bin/env bash
# The long waypoint training run of docs/env.md on one GPU (the GPU belongs to H-bench: it runs
# this script; H-env wrote it and ran only the CPU runs). Trains configs/env/waypoint.yaml with
# its own train: section (5 M env steps, 512 envs), then evaluates the policy, the untrained
# network and the PD NPC driver on the same 64 starts and seas; the report (lap time, obstacle
# hits, ...) lands in $OUT/waypoint/report.md and report.json.
#   bash bench/train_env_gpu.sh                  # OUT defaults to out/train_env_gpu
#   WHEELS=/path/to/wheels bash bench/train_env_gpu.sh --timesteps 2000000
# Brax is installed when missing (from $WHEELS when given: the device machines have no network).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python}"
OUT="${OUT:-out/train_env_gpu}"
if ! "$PY" -c "import brax" 2>/dev/null; then
  if [ -n "${WHEELS:-}" ]; then
    "$PY" -m pip install -q --no-index --find-links "$WHEELS" "brax>=0.12"
  else
    "$PY" -m pip install -q "brax>=0.12"
  fi
fi
"$PY" -c "import jax, brax; print('jax', jax.__version__, 'brax', brax.__version__, jax.devices())"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version --format=csv
mkdir -p "$OUT"
"$PY" -m wavejax train-env configs/env/waypoint.yaml --out "$OUT/waypoint" "$@" \
  2>&1 | tee "$OUT/waypoint.log"
cat "$OUT/waypoint/report.md"
