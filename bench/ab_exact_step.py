"""The exact mode's step (session 10's Chebyshev) against session 9's Newton, in one process.

    python bench/ab_exact_step.py [--points M] [--rounds R] [--repeats K] [--no-record]
    python bench/ab_exact_step.py --step N [--steps S] [--rounds R] [--repeats K]

``newton2``: session 9's exact mode, 2 fixed-point rounds then Newton steps
(``waves._newton_raw(..., chebyshev=False)``, the same code as session 9's).
``chebyshev1``: ``wavejax.waves``' directional path, 1 round then Chebyshev's third-order steps.
For ``analytic/exact1``, ``analytic/exact2`` and the cheapest finite differences at the accuracy
bar (``fd(δ=0.005)/iter5``, the same in both forms), each form is compiled with the layers as an
argument and timed, rounds alternating (``ab_sincos.ab_rounds``); the reference sea, 300 m
square, is directional. One JSON line per measurement in
``bench/results/exact_step_<platform>.jsonl``. On a CPU, run it under
``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false taskset -c 1`` for one thread. ``--step N``
instead times the work unit's whole step (a rollout of S steps) at N boats with each mode as its
sampling, both forms, rounds alternating, on one fleet (rows ``bench: exact_step_fleet``).
"""

from __future__ import annotations

import contextlib
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import ab_sincos  # noqa: E402
import harness  # noqa: E402
import run as R  # noqa: E402

from wavejax import fleet, waves  # noqa: E402

MODES = {
    "fd(δ=0.005)/iter5": ab_sincos.MODES["fd(δ=0.005)/iter5"],
    "analytic/exact1": dict(height_mode=1, normal_mode=1, exact_iterations=1),
    "analytic/exact2": dict(height_mode=1, normal_mode=1, exact_iterations=2),
}


@contextlib.contextmanager
def step_form(form: str, start: int | None = None):
    """The exact mode's directional path as ``form`` ("chebyshev" or "newton", session 9's) with
    ``start`` fixed-point rounds (default: the form's own, 1 or 2), restored on exit. The library
    reads both when a function is traced."""
    saved = waves._CHEBYSHEV_START_ROUNDS, waves._NEWTON_START_ROUNDS, waves._newton_raw
    if form == "newton":
        waves._NEWTON_START_ROUNDS = 2 if start is None else start
        waves._newton_raw = lambda c, q, it, radial: saved[2](c, q, it, radial, chebyshev=False)
    elif start is not None:
        waves._CHEBYSHEV_START_ROUNDS = start
    try:
        yield
    finally:
        waves._CHEBYSHEV_START_ROUNDS, waves._NEWTON_START_ROUNDS, waves._newton_raw = saved


def time_steps(
    forms: dict, n: int, steps: int, rounds: int, repeats: int, record: str | None
) -> list[dict]:
    """The work unit's rollout at ``n`` boats with each of :data:`MODES` as its sampling, under
    every form, rounds alternating; prints the best-of table."""
    config, params, state, _ = R.build_fleet("work_unit", n)
    dev = jax.devices()[0]
    rows, best = [], {}
    for rnd in range(rounds):
        for form, enter in forms.items():
            for name, kw in MODES.items():
                cfg = config.replace(sampling=waves.SamplingConfig(**kw))
                with enter():
                    compiled, comp_s = harness.compile_fn(
                        lambda p, s, cfg=cfg: fleet.rollout(cfg, p, s, steps, outputs=()),
                        params,
                        state,
                    )
                tm = harness.time_compiled(compiled, params, state, repeats=repeats, warmup=1)
                row = {
                    "bench": "exact_step_fleet",
                    "form": form,
                    "mode": name,
                    "round": rnd,
                    "n": n,
                    "steps": steps,
                    "device_kind": dev.device_kind,
                    **tm,
                    "boat_steps_per_s": n * steps / tm["median_s"],
                    "compile_s": comp_s,
                }
                rows.append(row)
                k = (form, name)
                best[k] = min(best.get(k, np.inf), tm["min_s"])
                print(
                    f"{form:10s} {name:18s} r{rnd}  {row['boat_steps_per_s']:.4g} boat-steps/s"
                    f"  min {1e3 * tm['min_s'] / steps:.3f} ms/step",
                    flush=True,
                )
                if record:
                    harness.record(record, row)
    print(f"\n{dev.device_kind}, the work unit's step at {n} boats, best of {rounds} × {repeats}:")
    for name in MODES:
        p, c = (best[(f, name)] for f in forms)
        print(
            f"  {name:18s} {' '.join(forms)}: {1e3 * p / steps:.3f} {1e3 * c / steps:.3f} "
            f"ms/step  {p / c:.2f}x"
        )
    return rows


def main(argv=None) -> list[dict]:
    ap = ab_sincos.ab_parser(__doc__)
    ap.add_argument("--step", type=int, default=0, help="time the whole step at this many boats")
    ap.add_argument("--steps", type=int, default=20)
    a = ap.parse_args(argv)
    forms = {"newton2": lambda: step_form("newton"), "chebyshev1": lambda: step_form("chebyshev")}
    record = None if a.no_record else f"exact_step_{jax.devices()[0].platform}"
    if a.step:
        return time_steps(forms, a.step, a.steps, a.rounds, a.repeats, record)
    lay = waves.effective_layers(waves.reference_profile())
    rng = np.random.default_rng(1)
    xz = jnp.asarray(rng.uniform(-300, 300, (a.points, 2)), jnp.float32)
    t = jnp.asarray(rng.uniform(0, 100, a.points), jnp.float32)
    rows, best = ab_sincos.ab_rounds(
        forms, MODES, lay, xz, t, a.rounds, a.repeats, "exact_step", record
    )
    fd = "fd(δ=0.005)/iter5"
    for form in forms:
        print(
            f"  {form}: {fd} / analytic/exact1 = "
            f"{best[(form, fd)] / best[(form, 'analytic/exact1')]:.2f}x"
        )
    return rows


if __name__ == "__main__":
    main()
