#!/usr/bin/env bash
# The GPU half of the benchmarks (issue 8), for one call of the device tool: every figure goes as
# a JSON line straight to $OUT (WAVEJAX_BENCH_RESULTS), so what ran comes back even if the call
# is stopped at its limit. Groups run in order of importance against one deadline.
#
#   bash bench/gpu_suite.sh 1    # work unit at 1e6, 1e7, LOD at 1e6, work unit at 1e4, 1e5
#   bash bench/gpu_suite.sh 2    # op traces of the work unit and LOD at 1e6, analytic / exact at 1e6
#   bash bench/gpu_suite.sh 3    # the stage profile at 1e6, LOD at 1e5 and 1e7
#   bash bench/gpu_suite.sh 4    # the short call: the work unit timed and traced at 1e6, LOD at 1e6
#   bash bench/gpu_suite.sh 5    # the shortest: the work unit timed and traced at 1e6
#   bash bench/gpu_suite.sh 6    # the work unit and LOD at 1e6, timed and traced, HLO and traces saved
#   bash bench/gpu_suite.sh 7    # 6, then the work unit without waves._keep (timed)
#   bash bench/gpu_suite.sh 8    # 7 without LOD: the work unit traced (saved), then without _keep
#   bash bench/gpu_suite.sh 9    # 8, then _keep as an optimization_barrier, then LOD traced
#   bash bench/gpu_suite.sh 10   # LOD at 1e6 traced (saved), the work unit timed, the accuracy sweep
#   bash bench/gpu_suite.sh 11   # the accuracy sweep alone (the sampler at 2^23 points, steps at 2^17)
#   bash bench/gpu_suite.sh 12   # the sampler's sin/cos and exact-step A/Bs, the work unit and LOD
#                                # at 1e6 timed, then the physics' fusion barriers A/B
#   bash bench/gpu_suite.sh 13   # the work unit and LOD at 1e6 timed, then more barriers A/B
#   bash bench/gpu_suite.sh 14   # barriers A/B in the LOD step, then more in the work unit
#   bash bench/gpu_suite.sh 16   # the sampler's GPU kernel: work unit and LOD at 1e6 with and
#                                # without it, 1e7 with it, then its A/B (shared phases, blocks)
#   bash bench/gpu_suite.sh 17   # the work unit at 1e6 with and without the kernel, the
#                                # equal-accuracy sampler A/B, LOD at 1e6 and the work unit at 1e7
#   bash bench/gpu_suite.sh 18   # 17 for a card other than the target's: the A/B first, LOD and
#                                # the work unit at 1e6 with the kernel, 1e7, then the kernels' tests
#   bash bench/gpu_suite.sh 19   # the shortest of 18: the A/B, the kernels' tests, 1e6, LOD
#   bash bench/gpu_suite.sh 20   # the target's card: the work unit at 1e6 with the kernel, the
#                                # equal-accuracy A/B, the kernels' tests, LOD at 1e6, 1e7, then
#                                # the work unit at 1e6 without the kernel
#   bash bench/gpu_suite.sh 21   # the shortest of 20: the work unit at 1e6, the A/B, the tests,
#                                # LOD at 1e6
#   bash bench/gpu_suite.sh 22   # the kernels' tests on the card, the work unit and LOD at 1e6
#   bash bench/gpu_suite.sh 23   # 22 without the tests, then LOD at 1e6 with a triangle buffer
#                                # of 1 % of N
#
# BUDGET_S (default 560) is the wall time the groups may use in all.
set -u
PART=${1:-1}
OUT=${OUT:-/tmp/gpu_out}
mkdir -p "$OUT"
export WAVEJAX_BENCH_RESULTS="$OUT" PYTHONUNBUFFERED=1 PYTHONPATH=.
# Identical programs (the one-boat loader's initial forces) compile once for all children.
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache
# 1e7 boats need most of the card; JAX's default preallocation (75 %) is too little.
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.94
PY=${PY:-python3}
START=$(date +%s)
END=$((START + ${BUDGET_S:-560}))
LOG="$OUT/log_part$PART.txt"

{
  nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv
  $PY -c 'import jax, numpy; print("jax", jax.__version__, "numpy", numpy.__version__, jax.devices())'
  nproc
} >"$OUT/machine_part$PART.txt" 2>&1
cat "$OUT/machine_part$PART.txt"

group() {  # group NAME CMD...: run CMD with what is left of the deadline, or skip it
  local name=$1; shift
  local left=$((END - $(date +%s)))
  if [ "$left" -lt 40 ]; then
    echo "=== $name: skipped ($left s left)" | tee -a "$LOG"
    return
  fi
  echo "=== $name ($left s left): $*" | tee -a "$LOG"
  timeout --signal=KILL "$left" "$@" 2>&1 | tee -a "$LOG"
  echo "=== $name done, rc ${PIPESTATUS[0]}, $(( $(date +%s) - START )) s in" | tee -a "$LOG"
}

RUN="$PY bench/run.py --device gpu --isolate on --steps 20 --repeats 7"
# The kernels' tests on the card: tests/conftest.py defaults JAX_PLATFORMS to cpu, so it is set
# empty here (JAX's default, the GPU); "-k auto" takes the tests' GPU parameters (MODES: "auto"
# only where the default backend is a GPU; "interpret" runs on the CPU in CI). Before session
# 17 this group ran on the host's CPU and never reached the card.
KTESTS="env JAX_PLATFORMS= $PY -m pytest -q -rA -o addopts= -p no:cacheprovider tests/test_exact_root.py tests/test_gerstner_kernel.py -k auto"
if [ "$PART" = 1 ]; then
  group wu_1e6 $RUN --variants work_unit --sizes 1000000
  group wu_1e7 $RUN --variants work_unit --sizes 10000000
  group lod_1e6 $RUN --variants lod --sizes 1000000
  group wu_small $RUN --variants work_unit --sizes 10000 100000
elif [ "$PART" = 4 ]; then
  # The short call: the work unit timed and traced at 1e6 (the baseline), then LOD at 1e6.
  group trace_wu_1e6 $PY bench/trace_ops.py --device gpu --variant work_unit --boats 1000000 --top 30 --steps 20 --repeats 7
  group lod_1e6 $RUN --variants lod --sizes 1000000
elif [ "$PART" = 5 ]; then
  # The shortest call: the work unit timed and traced at 1e6.
  group trace_wu_1e6 $PY bench/trace_ops.py --device gpu --variant work_unit --boats 1000000 --top 30 --steps 10 --repeats 5
elif [ "$PART" = 8 ] || [ "$PART" = 9 ]; then
  TR="$PY bench/trace_ops.py --device gpu --boats 1000000 --top 40 --steps 10 --repeats 5"
  group trace_wu_1e6 $TR --variant work_unit --save "$OUT/art"
  group nokeep_wu_1e6 $TR --variant work_unit --keep off --trace off
  if [ "$PART" = 9 ]; then
    group barrier_wu_1e6 $TR --variant work_unit --keep barrier --trace off
    group trace_lod_1e6 $TR --variant lod --save "$OUT/art"
  fi
elif [ "$PART" = 6 ] || [ "$PART" = 7 ]; then
  # Timed and traced at 1e6, the optimised HLO and the raw traces kept for reading offline;
  # part 7 then times the work unit without waves._keep.
  TR="$PY bench/trace_ops.py --device gpu --boats 1000000 --top 40 --steps 10 --repeats 5"
  group trace_wu_1e6 $TR --variant work_unit --save "$OUT/art"
  group trace_lod_1e6 $TR --variant lod --save "$OUT/art"
  if [ "$PART" = 7 ]; then
    group nokeep_wu_1e6 $TR --variant work_unit --keep off --trace off
  fi
elif [ "$PART" = 10 ] || [ "$PART" = 11 ]; then
  TR="$PY bench/trace_ops.py --device gpu --boats 1000000 --top 40 --steps 10 --repeats 5"
  ACC="$PY bench/run.py --device gpu --accuracy --no-run --accuracy-points 1048576 --accuracy-boats 131072 --repeats 5"
  if [ "$PART" = 10 ]; then
    group trace_lod_1e6 $TR --variant lod --save "$OUT/art"
    group wu_1e6 $TR --variant work_unit --trace off
  fi
  if [ "$PART" = 10 ]; then
    group accuracy $ACC --modes "fd(δ=0.005)/iter5" analytic/iter5 analytic/exact1 analytic/exact2
  else  # 8 probes of 2^20 boats: the sampler out of the launch-bound regime of 2^20 points
    group accuracy_8m $ACC --accuracy-points 8388608 --modes "fd(δ=0.005)/iter5" \
      analytic/iter5 analytic/exact1 analytic/exact2
  fi
elif [ "$PART" = 12 ]; then
  TR="$PY bench/trace_ops.py --device gpu --boats 1000000 --top 40 --steps 10 --repeats 5"
  group ab_sincos $PY bench/ab_sincos.py --points 8388608 --rounds 1
  group ab_exact_step $PY bench/ab_exact_step.py --points 8388608 --rounds 1
  group wu_1e6 $TR --variant work_unit --trace off
  group lod_1e6 $TR --variant lod --trace off
  group ab_barriers env OUT="$OUT" $PY bench/ab_barriers.py new new+pv+cf+bd+wp oldsc new+pv \
    new+cf new+bd new+wp
elif [ "$PART" = 13 ]; then
  # After the probes' barrier went into forces.compute_forces: the work unit and LOD at 1e6,
  # then the other stages' barriers on top of it.
  TR="$PY bench/trace_ops.py --device gpu --boats 1000000 --top 40 --steps 10 --repeats 5"
  group wu_1e6 $TR --variant work_unit --trace off
  group lod_1e6 $TR --variant lod --trace off
  group ab_barriers env OUT="$OUT" $PY bench/ab_barriers.py new new+bd new+wp new+cf
elif [ "$PART" = 14 ]; then
  # More barriers: the cheap tiers, drivers and sampler in the LOD step, then the work unit's.
  group ab_barriers_lod env OUT="$OUT" VARIANT=lod $PY bench/ab_barriers.py new new+ft+st+fm \
    new+npc new+ws
  group ab_barriers_wu env OUT="$OUT" $PY bench/ab_barriers.py new new+ws new+npc new+ig
elif [ "$PART" = 16 ]; then
  # Session 13's kernel (waves.SamplingConfig.gpu_kernel): the target's figures first.
  group wu_1e6_kernel $RUN --variants work_unit --sizes 1000000 --gpu-kernel auto
  group wu_1e6_xla $RUN --variants work_unit --sizes 1000000 --gpu-kernel off
  group lod_1e6_kernel $RUN --variants lod --sizes 1000000 --gpu-kernel auto
  group lod_1e6_xla $RUN --variants lod --sizes 1000000 --gpu-kernel off
  group wu_1e7_kernel $RUN --variants work_unit --sizes 10000000 --gpu-kernel auto
  group ab_kernel $PY bench/ab_gpu_kernel.py --points 8388608 --rounds 1 --repeats 9 --shared \
    --blocks 128x4
elif [ "$PART" = 17 ]; then
  # Session 14: the target's card first, then the equal-accuracy modes (the exact root
  # extrapolated), LOD and 1e7 with the kernel.
  group wu_1e6_kernel $RUN --variants work_unit --sizes 1000000 --gpu-kernel auto
  group wu_1e6_xla $RUN --variants work_unit --sizes 1000000 --gpu-kernel off
  group ab_exact $PY bench/ab_gpu_kernel.py --points 8388608 --rounds 1 --repeats 9 \
    --modes "fd(δ=0.005)/iter5" analytic/exact1 analytic/exact1x
  group lod_1e6_kernel $RUN --variants lod --sizes 1000000 --gpu-kernel auto
  group wu_1e7_kernel $RUN --variants work_unit --sizes 10000000 --gpu-kernel auto
elif [ "$PART" = 18 ]; then
  group ab_exact $PY bench/ab_gpu_kernel.py --points 8388608 --rounds 1 --repeats 9 \
    --modes "fd(δ=0.005)/iter5" analytic/exact1 analytic/exact1x
  group lod_1e6_kernel $RUN --variants lod --sizes 1000000 --gpu-kernel auto
  group wu_1e6_kernel $RUN --variants work_unit --sizes 1000000 --gpu-kernel auto
  group wu_1e7_kernel $RUN --variants work_unit --sizes 10000000 --gpu-kernel auto
  group kernel_tests $KTESTS
elif [ "$PART" = 19 ]; then
  group ab_exact $PY bench/ab_gpu_kernel.py --points 8388608 --rounds 1 --repeats 9 \
    --modes "fd(δ=0.005)/iter5" analytic/exact1 analytic/exact1x
  group kernel_tests $KTESTS
  group wu_1e6_kernel $RUN --variants work_unit --sizes 1000000 --gpu-kernel auto
  group lod_1e6_kernel $RUN --variants lod --sizes 1000000 --gpu-kernel auto
elif [ "$PART" = 20 ] || [ "$PART" = 21 ]; then
  # The target's figure, the equal-accuracy A/B and the exact kernel's first tests on a card,
  # LOD at 1e6; then (20 only) 1e7 and the work unit without the kernel (session 17's part 20
  # also timed two compaction experiments, since removed).
  group wu_1e6_kernel $RUN --variants work_unit --sizes 1000000 --gpu-kernel auto
  group ab_exact $PY bench/ab_gpu_kernel.py --points 8388608 --rounds 1 --repeats 9 \
    --modes "fd(δ=0.005)/iter5" analytic/exact1 analytic/exact1x
  group kernel_tests $KTESTS
  group lod_1e6_kernel $RUN --variants lod --sizes 1000000 --gpu-kernel auto
  if [ "$PART" = 20 ]; then
    group wu_1e7_kernel $RUN --variants work_unit --sizes 10000000 --gpu-kernel auto
    group wu_1e6_xla $RUN --variants work_unit --sizes 1000000 --gpu-kernel off
  fi
elif [ "$PART" = 22 ] || [ "$PART" = 23 ]; then
  # After session 17: the kernels' tests on the card, then the work unit and LOD at 1e6 again
  # (session 17's figures came from a working tree with every physics stack by selects).
  if [ "$PART" = 22 ]; then
    group kernel_tests $KTESTS
  fi
  group wu_1e6_kernel $RUN --variants work_unit --sizes 1000000 --gpu-kernel auto
  group lod_1e6_kernel $RUN --variants lod --sizes 1000000 --gpu-kernel auto
  if [ "$PART" = 23 ]; then
    # the spawn puts no boat in tier 1: what the triangle buffer's capacity alone costs
    group lod_1e6_tri1 env WAVEJAX_BENCH_TRIANGLE_FRACTION=0.01 $RUN --variants lod \
      --sizes 1000000 --gpu-kernel auto
  fi
elif [ "$PART" = 2 ]; then
  group trace_wu_1e6 $PY bench/trace_ops.py --device gpu --variant work_unit --boats 1000000 --top 30
  group trace_lod_1e6 $PY bench/trace_ops.py --device gpu --variant lod --boats 1000000 --top 30
  group analytic_exact_1e6 $RUN --variants analytic exact --sizes 1000000
else
  group profile_1e6 $PY bench/profile_step.py --device gpu --boats 1000000 --steps 20 --repeats 10
  group lod_1e5_1e7 $RUN --variants lod --sizes 100000 10000000
fi
ls -la "$OUT"
