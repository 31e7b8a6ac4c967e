"""The ``wavejax`` command line (SPEC §13): ``wavejax run SCENARIO.yaml`` and friends.

``python -m wavejax`` is the same command.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

TRAJECTORY_KEYS = ("position", "rotation", "velocity", "angular_velocity", "submerged_ratio",
                   "force", "torque", "throttle", "turning", "npc_state", "lod_tier")


def run_scenario(path: str, steps: int | None = None, boats: int | None = None,
                 out: str | None = None, save_state: str | None = None,
                 resume: str | None = None, chunk: int = 100, progress: bool = True,
                 quiet: bool = False) -> dict:
    """Simulate a scenario with a progress bar; write the trajectory (and state). Returns a
    summary dict (steps, boats, seconds, boat-steps per second, compile seconds, files)."""
    import jax
    import numpy as np
    from tqdm import tqdm

    from wavejax import fleet
    from wavejax.io import scenario, trajectory

    t_load = time.perf_counter()
    config, params, state, info = scenario.load(path, boats_override=boats)
    n_steps = int(steps if steps is not None else info["steps"])
    start_step = 0
    if resume:
        state, meta = trajectory.load_state(resume, state)
        start_step = int(meta.get("step", 0))
    n_boats = int(state.tier.shape[0])
    load_s = time.perf_counter() - t_load
    keys = TRAJECTORY_KEYS

    def make_chunk(k):
        @jax.jit
        def run(params, state):
            return fleet.rollout(config, params, state, k, outputs=keys + ("time",))
        return run

    chunk = max(1, min(chunk, n_steps))
    runners: dict[int, object] = {}
    collected: dict[str, list] = {k: [] for k in keys + ("time",)}
    compile_s = 0.0
    t0 = time.perf_counter()
    done = 0
    bar = tqdm(total=n_steps, unit="step", disable=not progress, desc=f"{n_boats} boats")
    while done < n_steps:
        k = min(chunk, n_steps - done)
        if k not in runners:
            tc = time.perf_counter()
            runners[k] = make_chunk(k).lower(params, state).compile()
            compile_s += time.perf_counter() - tc
        state, outs = runners[k](params, state)
        outs = jax.device_get(outs)
        for name in collected:
            collected[name].append(np.asarray(outs[name]))
        done += k
        bar.update(k)
        if not np.all(np.isfinite(outs["position"])):
            bar.close()
            raise FloatingPointError(f"non-finite positions by step {start_step + done}")
    bar.close()
    jax.block_until_ready(state)
    wall = time.perf_counter() - t0 - compile_s
    arrays = {k: np.concatenate(v, axis=0) for k, v in collected.items()}
    summary = {"scenario": path, "boats": n_boats, "steps": n_steps,
               "start_step": start_step, "load_s": round(load_s, 3),
               "compile_s": round(compile_s, 3), "run_s": round(wall, 3),
               "boat_steps_per_s": (n_boats * n_steps / wall) if wall > 0 else float("nan"),
               "device": jax.devices()[0].device_kind}
    if out:
        cfg = dict(info["config"], resolved={"boats": n_boats, "steps": n_steps,
                                             "start_step": start_step, "dt": info["dt"]})
        trajectory.save_trajectory(out, arrays, cfg)
        summary["out"] = out
    if save_state:
        trajectory.save_state(save_state, state, {"step": start_step + n_steps,
                                                  "scenario": path})
        summary["state"] = save_state
    if not quiet:
        print(json.dumps(summary))
    return summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wavejax", description="Batched boats on a Gerstner sea.")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="simulate a scenario and write its trajectory")
    r.add_argument("scenario")
    r.add_argument("--steps", type=int, default=None)
    r.add_argument("--boats", type=int, default=None, help="rescale the scenario's fleet")
    r.add_argument("--out", default=None, help="trajectory .npz")
    r.add_argument("--save-state", default=None)
    r.add_argument("--resume", default=None)
    r.add_argument("--chunk", type=int, default=100, help="steps per compiled chunk")
    r.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    from wavejax.io.config import ConfigError

    try:
        if args.cmd == "run":
            run_scenario(args.scenario, args.steps, args.boats, args.out or "trajectory.npz",
                         args.save_state, args.resume, args.chunk, not args.no_progress)
    except ConfigError as exc:
        print(f"wavejax: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
