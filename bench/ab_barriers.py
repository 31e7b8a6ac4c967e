"""The fleet step with fusion barriers around stages of the physics, and with session 8's sin/cos.

    python bench/ab_barriers.py FORM...      # env: N (10^6), STEPS (10), REPS (7), ROUNDS (1),
                                             # VARIANT (work_unit), OUT (bench/results)

Each FORM is parts joined by ``+``: ``new`` (the code as it is), ``oldsc`` (session 8's
``math.sincos32``, from ``bench/ab_sincos.py``), and ``jax.lax.optimization_barrier`` around the
outputs of ``pv`` (``forces._probe_vertical``, per probe), ``cf`` (``forces.compute_forces``),
``bd`` (``dynamics.boat_dynamics``), ``wp`` (``forces.wave_push_pipeline``), ``ws``
(``waves.sample``), ``npc`` (``drivers.npc_update``), ``ig`` (``applier.integrate``), and the
cheap tiers' ``ft`` (``lod.follow_targets``), ``st`` (``lod.single_target``) and ``fm``
(``drivers.fallback_move``). On XLA:GPU a barrier ends the fusions at that point (XLA:CPU
removes it before fusion). Session 9 asked whether the H100's largest physics kernel (a loop
fusion over ``[N, 3]`` outputs, 1.07 ms per step at 10^6 boats in session 7) recomputes each
boat's chain per output component; session 10 found ``pv`` 1.25× faster for the work unit at
10^6 boats, and put that barrier in ``forces.compute_forces``. One fleet is built; every form is
compiled and timed on it (median of REPS calls of STEPS steps), rows to
``ab_barriers_<variant>.jsonl``.
"""

import contextlib
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import harness  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import run as R  # noqa: E402
from ab_sincos import previous_sincos32, sincos_form  # noqa: E402

from wavejax import applier as app  # noqa: E402
from wavejax import drivers, dynamics, fleet, forces, lod, waves  # noqa: E402

# form part -> (module, function) whose outputs get a barrier (pv has one in the library since
# session 10: a second adds nothing)
STAGES = {
    "pv": (forces, "_probe_vertical"),
    "cf": (forces, "compute_forces"),
    "bd": (dynamics, "boat_dynamics"),
    "wp": (forces, "wave_push_pipeline"),
    "ws": (waves, "sample"),
    "npc": (drivers, "npc_update"),
    "ig": (app, "integrate"),
    "ft": (lod, "follow_targets"),
    "st": (lod, "single_target"),
    "fm": (drivers, "fallback_move"),
}


@contextlib.contextmanager
def form_applied(parts: set[str]):
    """The library traced with ``parts``' barriers (and ``oldsc``'s sin/cos) inside."""
    saved = {k: getattr(mod, name) for k, (mod, name) in STAGES.items()}

    def barrier_after(fn):
        return lambda *a, **k: jax.lax.optimization_barrier(fn(*a, **k))

    try:
        for k in parts & STAGES.keys():
            mod, name = STAGES[k]
            setattr(mod, name, barrier_after(saved[k]))
        with sincos_form(previous_sincos32) if "oldsc" in parts else contextlib.nullcontext():
            yield
    finally:
        for k, (mod, name) in STAGES.items():
            setattr(mod, name, saved[k])


def main() -> list[dict]:
    n = int(os.environ.get("N", 1_000_000))
    steps = int(os.environ.get("STEPS", 10))
    reps = int(os.environ.get("REPS", 7))
    variant = os.environ.get("VARIANT", "work_unit")
    out = os.environ.get("OUT") or harness.RESULTS
    dev = jax.devices()[0].device_kind
    t0 = time.perf_counter()
    config, params, state, _ = R.build_fleet(variant, n)
    jax.block_until_ready(state)
    print(f"{dev}: built {n} boats ({variant}) in {time.perf_counter() - t0:.1f} s", flush=True)
    rows = []
    for rnd in range(int(os.environ.get("ROUNDS", 1))):
        for form in sys.argv[1:]:
            t0 = time.perf_counter()
            with form_applied(set(form.split("+"))):
                c = (
                    jax.jit(lambda p, s: fleet.rollout(config, p, s, steps, outputs=R.OUTPUTS))
                    .lower(params, state)
                    .compile()
                )
            comp = time.perf_counter() - t0
            fin, _ = c(params, state)
            tm = harness.time_compiled(c, params, state, repeats=reps, warmup=0)
            ok = bool(jnp.all(jnp.isfinite(fin.body.position)))
            row = dict(
                harness.environment(),
                bench="ab_barriers",
                variant=variant,
                form=form,
                round=rnd,
                n=n,
                steps=steps,
                compile_s=comp,
                **tm,
                boat_steps_per_s=n * steps / tm["median_s"],
                finite=ok,
                timestamp=time.strftime("%Y-%m-%dT%H:%M:%S"),
            )
            rows.append(row)
            print(
                f"{form:16s} r{rnd} {row['boat_steps_per_s']:.4e} boat-steps/s  median "
                f"{1e3 * tm['median_s'] / steps:.3f} ms/step  min "
                f"{1e3 * tm['min_s'] / steps:.3f}  compile {comp:.1f} s  finite {ok}",
                flush=True,
            )
            with open(os.path.join(out, f"ab_barriers_{variant}.jsonl"), "a") as f:
                f.write(json.dumps(row) + "\n")
            del c, fin
    return rows


if __name__ == "__main__":
    main()
