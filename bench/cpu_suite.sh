#!/usr/bin/env bash
# The CPU half of the benchmarks (issue 8, 11), in order of importance, one command at a time
# (the host is shared: never two heavy runs at once). Figures append to bench/results/*.jsonl,
# each line with the load average it ran at.
set -u
export PYTHONUNBUFFERED=1 PYTHONPATH=.
PY=${PY:-/work/venv/bin/python}
R="$PY bench/run.py --device cpu --repeats 5"
step() { echo "=== $(date +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg): $*"; "$@"; }
step $R --variants work_unit --sizes 4096 --peers
step $R --variants analytic exact lod collisions --sizes 4096
step $R --variants work_unit lod --sizes 100000 --peers --peer-max 100000
step $PY bench/profile_step.py --device cpu --boats 4096 --steps 20 --repeats 10
step $PY bench/bench_shard.py --device cpu --sizes 4096 --variants work_unit --steps 10
step $R --variants work_unit --sizes 100 1000 10000 --peers
step $R --variants work_unit --sizes 1000000
step $R --no-run --accuracy --accuracy-boats 4096 --modes "fd(δ=0.5)/iter3" "fd(δ=0.005)/iter4" "fd(δ=0.005)/iter5" "fd(δ=0.005)/exact" "analytic/iter4" "analytic/iter5" "analytic/exact"
step $R --variants mjx --sizes 1000
step $PY bench/mujoco_peer.py --sizes 4096 --boxes-per-model 1 16 64 256
step $PY bench/profile_step.py --device cpu --boats 4096 --variant lod --steps 20 --repeats 10
echo "=== $(date +%H:%M:%S) all done"
