"""Where the time of one fleet step goes, and how many XLA programs a step is.

    python bench/profile_step.py [--boats 4096] [--variant work_unit] [--repeats 10]
                                 [--steps 20] [--trace DIR] [--device cpu|gpu]

1. Programs. The jitted step is lowered and compiled once; the script counts the HLO modules in
   the compiled text (1 means one XLA program), the ``while`` loops (the fixed-point rounds and,
   in a rollout, the scan), fusions and host callbacks (0 expected), and counts the backend
   compilations of a jitted K-step rollout on its first and second call through
   ``jax.monitoring`` (1, then 0: one program for the whole rollout, no recompiles).
2. Stages. Each stage of ``wavejax.fleet.step`` (its ``jax.named_scope`` names: commands, sea,
   drivers, physics = dynamics + forces + applier, cheap_tiers, collisions, props) is jitted on
   its own, fed with what the previous stage produced for the same fleet, and timed with the
   benchmark protocol (compile apart, warm-up discarded, median of ``--repeats``, each call
   ``block_until_ready``). The water sampling inside WaterForces (``waves.sample`` at the 8
   probes) is timed apart too, so "forces excl. sampling" is the rest of WaterForces. A stage
   alone pays its own dispatch and reads and writes its inputs and outputs in memory, which the
   fused step does not, so the stages add up to a bit more than the step.
3. ``--trace DIR`` writes a ``jax.profiler`` trace of a few rollout calls (open it in Perfetto or
   TensorBoard: the named scopes show as op-name prefixes).

Results go to the screen and to ``bench/results/profile_<device>.jsonl``.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
for _p in (str(HERE.parent), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)


def count_programs(config, params, state, inputs, steps: int):
    """HLO-level counts of the jitted step, and compilations of a jitted rollout.

    Returns ``(counts, compiled_step, step_compile_s, jitted_rollout)``."""
    import jax
    import jax.monitoring as mon

    from wavejax import fleet

    t0 = time.perf_counter()
    compiled = (
        jax.jit(lambda p, s, i: fleet.step(config, p, s, i)).lower(params, state, inputs).compile()
    )
    step_compile_s = time.perf_counter() - t0
    text = compiled.as_text()
    out = {
        "hlo_modules": len(re.findall(r"^HloModule ", text, flags=re.M)),
        "while_loops": len(re.findall(r"\bwhile\(%", text)),
        "fusions": len(re.findall(r"\bfusion\(%", text)),
        "host_callbacks": len(re.findall(r"callback", text)),
        "custom_calls": len(re.findall(r"custom-call\(", text)),
        "hlo_instructions": sum(1 for line in text.splitlines() if " = " in line),
    }
    events: list[float] = []

    def listener(event, duration, **kw):
        if "backend_compile" in event:
            events.append(duration)

    mon.register_event_duration_secs_listener(listener)
    try:
        run = jax.jit(lambda p, s: fleet.rollout(config, p, s, steps, outputs=()))
        jax.block_until_ready(run(params, state))
        out["rollout_compiles_first_call"] = len(events)
        out["rollout_backend_compile_s"] = sum(events)
        events.clear()
        jax.block_until_ready(run(params, state))
        out["rollout_compiles_second_call"] = len(events)
    finally:
        try:
            mon.unregister_event_duration_listener(listener)
        except Exception:  # noqa: BLE001 - older jax has no unregister
            pass
    return out, compiled, step_compile_s, run


def stage_functions(config, params, state, inputs):
    """``[(name, compiled, args, compile_s)]``: the step's stages as separate jitted functions,
    chained on real data. Every array (params, state, the time) is an argument, never a
    captured constant, so XLA cannot fold what the real step cannot."""
    import harness
    import jax
    import jax.numpy as jnp

    from wavejax import applier as app
    from wavejax import collisions as coll
    from wavejax import drivers, dynamics, forces, lod, props, sea, waves
    from wavejax import math as wm
    from wavejax.fleet import triangle_points

    n = state.tier.shape[0]
    dt = config.dt
    fdt = state.body.position.dtype
    lead = jax.tree_util.tree_leaves(params.stats)[0].shape[0]
    sa = None if lead == 1 and n != 1 else 0

    def squeeze(st):
        return jax.tree_util.tree_map(lambda x: x[0], st) if sa is None else st

    t = state.step.astype(fdt) * jnp.asarray(dt, fdt)
    stages = []

    def add(name, fn, *args):
        compiled, comp = harness.compile_fn(fn, params, *args)
        out = compiled(params, *args)
        stages.append((name, compiled, (params,) + args, comp))
        return out

    def commands_fn(pr, b, c):
        return jax.vmap(app.apply_commands, in_axes=(sa, 0, 0))(squeeze(pr.stats).hull, b, c)

    body = add("commands", commands_fn, state.body, inputs.commands)

    def sea_fn(pr, ss, cmd):
        s2 = sea.sea_step(pr.sea, ss, cmd, pr.sea_point, pr.areas, dt)
        return s2, waves.effective_layers(s2.active)

    sea_state, layers = add("sea", sea_fn, state.sea, inputs.sea)

    def drv_fn(pr, npc_state, b, last, cmd):
        tgt = b.position[pr.chase_boats[jnp.maximum(pr.chase_slot, 0)]]
        return jax.vmap(drivers.npc_step, in_axes=(sa, 0, 0, 0, 0, 0, 0, 0, None, None))(
            squeeze(pr.stats).npc,
            npc_state,
            pr.route,
            b,
            last,
            tgt,
            pr.chase_slot >= 0,
            cmd,
            None,
            dt,
        )

    npc_state, th, tu, anc, steer = add(
        "drivers", drv_fn, state.npc, body, state.last, inputs.npc_command
    )
    dyn_in = dynamics.DynamicsInputs(
        throttle=th,
        turning=tu,
        boost_thrust=inputs.boost_thrust,
        boost_torque_reduction=inputs.boost_torque_reduction,
        anchor=anc,
    )

    def dyn_fn(pr, ds, di, b, last, ext):
        return jax.vmap(
            lambda st, d, i, bb, la, e: dynamics.boat_dynamics(
                st.hull, st.forces, st.dynamics, d, i, bb, la, dt, pending=e
            ),
            in_axes=(sa, 0, 0, 0, 0, 0),
        )(squeeze(pr.stats), ds, di, b, last, ext)

    dyn, pending = add(
        "dynamics", dyn_fn, state.dynamics, dyn_in, body, state.last, inputs.external
    )

    def samp_fn(pr, b, lay, tt):
        def one(st, bb):
            w = bb.position + wm.rotate(bb.rotation, st.hull.probe_position)
            return waves.sample(lay, w[:, jnp.asarray([0, 2])], tt, config.sampling, dt)

        return jax.vmap(one, in_axes=(sa, 0))(squeeze(pr.stats), b)

    add("  water sampling (8 probes)", samp_fn, body, layers, t)

    def forces_fn(pr, b, lay, fs, pend, tt):
        return jax.vmap(
            lambda st, bb, f, pe: forces.compute_forces(
                st.hull,
                st.forces,
                st.filters,
                bb,
                lay,
                tt,
                f,
                pe,
                dt,
                config.sampling,
                pr.env,
                config.features,
            ),
            in_axes=(sa, 0, 0, 0),
        )(squeeze(pr.stats), b, fs, pend)

    result, fstate = add(
        "forces (WaterForces + filters)", forces_fn, body, layers, state.forces, pending, t
    )

    def integ_fn(pr, b, res):
        return jax.vmap(
            lambda st, bb, f, tq: app.integrate(st.hull, st.applier, bb, f, tq, dt),
            in_axes=(sa, 0, 0, 0),
        )(squeeze(pr.stats), b, res.force, res.torque)

    new_body = add("applier (integrate)", integ_fn, body, result)

    if config.collisions:

        def coll_fn(pr, b):
            st = squeeze(pr.stats)
            half = 0.5 * jnp.broadcast_to(st.hull.size, (n, 3))
            mass = jnp.broadcast_to(st.hull.mass, (n,))
            com = jnp.broadcast_to(st.hull.center_of_mass, (n, 3))
            cp = pr.collision.replace(max_collision_iterations=config.max_collision_iterations)
            return coll.resolve(b, half, mass, com, pr.obstacles, cp, config.broad_phase)

        add("collisions", coll_fn, new_body)

    if config.lod:

        def cheap_fn(pr, b, st_align, steer_xz, tier, lay, tt):
            st = squeeze(pr.stats)
            xz, yaw = jax.vmap(drivers.fallback_move, in_axes=(sa, 0, 0, None))(
                st.npc, b, steer_xz, dt
            )
            pos = jnp.stack([xz[:, 0], b.position[:, 1], xz[:, 1]], -1)
            return jax.vmap(
                lod.simple_water_align, in_axes=(sa, 0, 0, 0, 0, None, None, None, None, None)
            )(
                st.lod,
                lod.align_mode(tier),
                st_align,
                pos,
                yaw,
                lay,
                tt,
                triangle_points(st.hull),
                config.sampling,
                dt,
            )

        add(
            "cheap_tiers (all boats, masked)",
            cheap_fn,
            body,
            lod.init_align(body.position, body.rotation),
            steer,
            state.tier,
            layers,
            t,
        )

    def props_fn(pr, ps, ds, res):
        st = squeeze(pr.stats)
        ms = dynamics.max_speed(st.hull, st.dynamics, st.forces.forward_drag, st.forces.drag_mode)
        vh = wm.safe_norm(wm.flatten_y(res.velocity))
        va = wm.safe_norm(res.velocity)
        return jax.vmap(props.prop_step, in_axes=(sa, 0, 0, 0, 0, 0, None))(
            st.props, ps, ds.throttle, ds.turning, wm.safe_div(va, ms), wm.safe_div(vh, ms), dt
        )

    add("props", props_fn, state.props, dyn, result)
    del npc_state, sea_state, fstate
    return stages


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--boats", type=int, default=4096)
    ap.add_argument("--variant", default="work_unit")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--steps", type=int, default=20, help="steps of the rollout compared")
    ap.add_argument("--trace", default=None, help="write a jax.profiler trace to this folder")
    ap.add_argument("--device", choices=("cpu", "gpu"), default=None)
    args = ap.parse_args(argv)
    if args.device == "cpu":
        os.environ["JAX_PLATFORMS"] = "cpu"
    elif args.device == "gpu":
        os.environ.setdefault("JAX_PLATFORMS", "cuda")

    import harness
    import jax
    import run as bench_run

    from wavejax import fleet

    n = args.boats
    env = harness.environment()
    print(
        f"device {env['device_kind']}, jax {env['jax']}, N = {n}, variant {args.variant}, "
        f"load average {bench_run.env_row().get('loadavg')}"
    )
    config, params, state, _ = bench_run.build_fleet(args.variant, n)
    inputs = fleet.no_inputs(n, state.body.position.dtype)
    device = "gpu" if jax.devices()[0].platform != "cpu" else "cpu"

    progs, step_c, step_compile, ro = count_programs(config, params, state, inputs, args.steps)
    print("programs:", ", ".join(f"{k} {v}" for k, v in progs.items()))
    harness.record(
        f"profile_{device}",
        {"bench": "programs", "variant": args.variant, "n": n, **progs, **bench_run.env_row()},
    )

    rows = []
    t_full = bench_run.timed(step_c, (params, state, inputs), args.repeats)
    ro_compile = progs["rollout_backend_compile_s"]
    t_ro = bench_run.timed(ro, (params, state), max(5, args.repeats // 2))
    per_step_ro = t_ro["median_s"] / args.steps
    cpu_step_ro = t_ro["cpu_s_per_call"] / args.steps
    rows.append(
        {
            "stage": "full step (jit, one call)",
            "ms": 1e3 * t_full["median_s"],
            "cpu_ms": 1e3 * t_full["cpu_s_per_call"],
            "compile_s": step_compile,
        }
    )
    rows.append(
        {
            "stage": f"full step (in a {args.steps}-step rollout)",
            "ms": 1e3 * per_step_ro,
            "cpu_ms": 1e3 * cpu_step_ro,
            "compile_s": ro_compile,
        }
    )
    total = total_cpu = 0.0
    for name, c, fargs, comp in stage_functions(config, params, state, inputs):
        tm = bench_run.timed(c, fargs, args.repeats)
        rows.append(
            {
                "stage": name,
                "ms": 1e3 * tm["median_s"],
                "cpu_ms": 1e3 * tm["cpu_s_per_call"],
                "compile_s": comp,
            }
        )
        if not name.startswith("  "):
            total += tm["median_s"]
            total_cpu += tm["cpu_s_per_call"]
    rows.append(
        {
            "stage": "sum of the stages",
            "ms": 1e3 * total,
            "cpu_ms": 1e3 * total_cpu,
            "compile_s": 0.0,
        }
    )
    samp = next(r for r in rows if r["stage"].startswith("  water"))
    frc = next(r for r in rows if r["stage"].startswith("forces"))
    rows.insert(
        rows.index(frc) + 1,
        {
            "stage": "  forces excl. sampling",
            "ms": frc["ms"] - samp["ms"],
            "cpu_ms": frc["cpu_ms"] - samp["cpu_ms"],
            "compile_s": 0.0,
        },
    )
    for r in rows:
        r["pct_of_step_cpu"] = 100.0 * r["cpu_ms"] / (1e3 * cpu_step_ro)
        r["boat_steps_per_s"] = n / (r["ms"] * 1e-3) if r["ms"] > 0 else float("inf")
        harness.record(
            f"profile_{device}",
            {"bench": "stage", "variant": args.variant, "n": n, **r, **bench_run.env_row()},
        )
    harness.print_table(
        rows, ["stage", "ms", "cpu_ms", "pct_of_step_cpu", "boat_steps_per_s", "compile_s"]
    )

    if args.trace:
        with jax.profiler.trace(args.trace):
            for _ in range(3):
                jax.block_until_ready(ro(params, state))
        print("trace written to", args.trace)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
