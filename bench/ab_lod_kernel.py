"""The LOD step with the cheap tiers' kernel (``wavejax.lod_kernel``) against the step without it,
in one process, and the work unit beside them for the LOD ratio of issue 8.

    python bench/ab_lod_kernel.py [--sizes 1000000] [--steps 20] [--repeats 7] [--rounds 2]
                                  [--no-baseline] [--save-hlo DIR]

For each fleet size the benchmark's LOD fleet (``bench/run.py``'s ``lod`` variant) is compiled
twice, with ``lod_kernel.ON_AUTO`` on and off (the switch is read when the step is traced), and
the two are timed in alternating rounds (median of ``--repeats`` calls a round, warm-up
discarded, ``block_until_ready``). Both are then run once from the same state and their final
states compared: the largest difference of any position (m) and rotation component (of q or
−q, the same rotation, whichever is nearer), and
whether the tiers and overflow counts agree. With the baseline, the work unit at the largest
size is timed too, and the LOD/work-unit ratio of each form printed. One JSON line per form
goes to ``bench/results/ab_lod_kernel.jsonl``.
"""

from __future__ import annotations

import argparse
import os
import sys

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import harness  # noqa: E402
import run as bench_run  # noqa: E402

from wavejax import fleet, lod_kernel  # noqa: E402

SAVE_HLO = ""  # a folder for the optimised programs' text (--save-hlo)


def _compiled(fleet_, steps, kernel_on, name=""):
    """``(compiled rollout, compile s, params, state)`` of a built fleet, the kernel on or off
    (the switch is read while the step is traced)."""
    lod_kernel.ON_AUTO = kernel_on
    config, params, state, _ = fleet_
    outputs = bench_run.OUTPUTS + ("lod_tier",)

    def fn(p, s):
        return fleet.rollout(config, p, s, steps, outputs=outputs)

    compiled, comp_s = harness.compile_fn(fn, params, state)
    text = compiled.as_text()
    conds = harness.conditionals_of(text)
    print(f"  {len(conds)} conditionals in the optimised program: {conds}", flush=True)
    if SAVE_HLO and name:
        import gzip

        os.makedirs(SAVE_HLO, exist_ok=True)
        with gzip.open(os.path.join(SAVE_HLO, f"hlo_{name}.txt.gz"), "wt") as f:
            f.write(text)
    return compiled, comp_s, params, state


def main(argv=None) -> list[dict]:
    bench_run._setup_platform(None, "float32")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1_000_000])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--save-hlo", default="", help="write the optimised programs' text here")
    a = ap.parse_args(argv)
    global SAVE_HLO
    SAVE_HLO = a.save_hlo
    kind = jax.devices()[0].device_kind
    rows = []
    for n in a.sizes:
        forms = {}
        built = bench_run.build_fleet("lod", n)  # one fleet for both forms
        for name, on in (("kernel", True), ("jnp", False)):
            forms[name] = _compiled(built, a.steps, on, f"lod_{name}_{n}")
            print(f"{kind} N={n} {name}: compiled in {forms[name][1]:.1f} s", flush=True)
        best = {name: [] for name in forms}
        for _ in range(a.rounds):
            for name, (compiled, _, params, state) in forms.items():
                tm = harness.time_compiled(compiled, params, state, repeats=a.repeats)
                best[name].append(tm["median_s"])
        finals = {}
        for name, (compiled, _, params, state) in forms.items():
            finals[name] = jax.device_get(compiled(params, state))
        (fk, ok), (fj, oj) = finals["kernel"], finals["jnp"]
        dpos = float(np.max(np.abs(fk.body.position - fj.body.position)))
        # q and −q are one rotation (a yaw at ±π takes either sign by rounding): the nearer sign
        qk, qj = np.asarray(fk.body.rotation), np.asarray(fj.body.rotation)
        drot = float(np.max(np.minimum(np.abs(qk - qj).max(axis=-1), np.abs(qk + qj).max(axis=-1))))
        same_tiers = bool(np.array_equal(ok["lod_tier"], oj["lod_tier"]))
        same_over = bool(np.array_equal(ok["lod_overflow"], oj["lod_overflow"]))
        finite = bool(np.all(np.isfinite(fk.body.position)))
        for name in forms:
            med = float(np.median(best[name]))
            row = {
                "device_kind": kind,
                "form": name,
                "boats": n,
                "steps": a.steps,
                "compile_s": forms[name][1],
                "round_medians_s": best[name],
                "boat_steps_per_s": n * a.steps / med,
                "max_position_diff_m": dpos,
                "max_rotation_diff": drot,
                "same_tiers": same_tiers,
                "same_overflow": same_over,
                "finite": finite,
            }
            rows.append(row)
            print(
                f"{kind} LOD N={n} {name}: {row['boat_steps_per_s']:.4g} boat-steps/s "
                f"(round medians {', '.join(f'{x * 1e3:.2f}' for x in best[name])} ms a call "
                f"of {a.steps} steps)",
                flush=True,
            )
        print(
            f"  kernel / jnp: {rows[-2]['boat_steps_per_s'] / rows[-1]['boat_steps_per_s']:.3f}; "
            f"final states: max |Δposition| {dpos:.3g} m, max |Δrotation| {drot:.3g}, "
            f"tiers equal {same_tiers}, overflow equal {same_over}, finite {finite}",
            flush=True,
        )
        del forms, built
    if not a.no_baseline:
        n = max(a.sizes)
        compiled, comp_s, params, state = _compiled(
            bench_run.build_fleet("work_unit", n), a.steps, True, f"work_unit_{n}"
        )
        tms = [
            harness.time_compiled(compiled, params, state, repeats=a.repeats)["median_s"]
            for _ in range(a.rounds)
        ]
        wu = n * a.steps / float(np.median(tms))
        rows.append(
            {
                "device_kind": kind,
                "form": "work_unit",
                "boats": n,
                "steps": a.steps,
                "compile_s": comp_s,
                "round_medians_s": tms,
                "boat_steps_per_s": wu,
            }
        )
        print(f"{kind} work unit N={n}: {wu:.4g} boat-steps/s, compile {comp_s:.1f} s")
        for r in rows:
            if r["boats"] == n and r["form"] in ("kernel", "jnp"):
                print(
                    f"  LOD ({r['form']}) / work unit at N={n}: {r['boat_steps_per_s'] / wu:.2f}x"
                )
    for r in rows:
        harness.record("ab_lod_kernel", r)
    return rows


if __name__ == "__main__":
    main()
