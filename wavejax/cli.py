"""The ``wavejax`` command line (SPEC §13): ``wavejax run SCENARIO.yaml`` and friends.

``python -m wavejax`` is the same command.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

TRAJECTORY_KEYS = (
    "position",
    "rotation",
    "velocity",
    "angular_velocity",
    "submerged_ratio",
    "force",
    "torque",
    "throttle",
    "turning",
    "npc_state",
    "lod_tier",
    "amplitude",
    "tweener_phase",
    "prop_angle",
)


def run_scenario(
    path: str,
    steps: int | None = None,
    boats: int | None = None,
    out: str | None = None,
    save_state: str | None = None,
    resume: str | None = None,
    chunk: int = 100,
    progress: bool = True,
    quiet: bool = False,
    devices: int | None = None,
) -> dict:
    """Simulate a scenario with a progress bar; write the trajectory (and state). Returns a
    summary dict (steps, boats, seconds, boat-steps per second, compile seconds, files).

    With more than one device present (and ``devices`` not 1) the fleet axis is sharded over the
    first ``devices`` of them (default: all), SPEC §12 (``wavejax.shard``): inert boats pad the
    fleet to a multiple of the device count and are left out of the trajectory and the saved
    state."""
    import jax
    import numpy as np
    from tqdm import tqdm

    from wavejax import fleet
    from wavejax.io import scenario, trajectory

    # The arguments are checked before the scenario loads (and compiles): no step count, chunk
    # or state file is fixed up silently.
    if steps is not None and (isinstance(steps, bool) or int(steps) != steps or steps < 1):
        raise RunArgumentError(f"--steps {steps}: must be a whole number >= 1")
    if isinstance(chunk, bool) or int(chunk) != chunk or chunk < 1:
        raise RunArgumentError(f"--chunk {chunk}: must be a whole number >= 1")
    if resume:
        resume = trajectory.state_path(resume)  # a ConfigError naming the file if missing
    t_load = time.perf_counter()
    config, params, state, info = scenario.load(path, boats_override=boats)
    n_steps = int(steps if steps is not None else info["steps"])
    start_step = 0
    if resume:
        state, meta = trajectory.load_state(resume, state)
        start_step = int(meta.get("step", 0))
    n_boats = int(state.tier.shape[0])
    n_dev = _device_count(devices)
    mesh = None
    if n_dev > 1:
        from wavejax import shard

        mesh = shard.fleet_mesh(n_dev)
        params, state = shard.shard_fleet(config, params, state, mesh, pad=True)
    load_s = time.perf_counter() - t_load
    keys = TRAJECTORY_KEYS
    # With LOD buffers, count the boat-steps that ran a cheaper path than their tier.
    buffered = config.lod and (config.lod_capacity > 0 or config.lod_triangle_capacity > 0)
    extra = ("time", "lod_overflow") if buffered else ("time",)

    def make_chunk(k):
        # One executable for every chunk: the steps are a traced count up to k, so the last,
        # shorter chunk reuses it (a k-step scan for it compiled the whole step again). The
        # sharded rollout keeps its scan, one program per chunk length.
        if mesh is not None:
            return jax.jit(
                lambda params, state, n: shard.sharded_rollout(
                    config, params, state, k, outputs=keys + extra, mesh=mesh
                )
            )
        return jax.jit(
            lambda params, state, n: fleet.rollout_upto(
                config, params, state, k, n, outputs=keys + extra
            )
        )

    chunk = max(1, min(chunk, n_steps))
    runners = _runner_cache(config, params, state) if mesh is None else {}
    collected: dict[str, list] = {k: [] for k in keys + ("time",)}
    overflow = 0
    compile_s = 0.0
    t0 = time.perf_counter()
    done = 0
    bar = tqdm(total=n_steps, unit="step", disable=not progress, desc=f"{n_boats} boats")
    while done < n_steps:
        k = min(chunk, n_steps - done)
        size = chunk if mesh is None else k  # the executable's chunk length
        if size not in runners:
            tc = time.perf_counter()
            runners[size] = make_chunk(size).lower(params, state, np.int32(k)).compile()
            compile_s += time.perf_counter() - tc
        state, outs = runners[size](params, state, np.int32(k))
        outs = jax.device_get(outs)
        for name in collected:
            a = np.asarray(outs[name])[:k]  # a shorter chunk's unused rows dropped
            collected[name].append(a[:, :n_boats] if a.ndim > 1 else a)  # padding dropped
        if buffered:
            overflow += int(np.sum(outs["lod_overflow"]))
        done += k
        bar.update(k)
        if not np.all(np.isfinite(collected["position"][-1])):
            bar.close()
            raise FloatingPointError(f"non-finite positions by step {start_step + done}")
    bar.close()
    jax.block_until_ready(state)
    wall = time.perf_counter() - t0 - compile_s
    arrays = {k: np.concatenate(v, axis=0) for k, v in collected.items()}
    summary = {
        "scenario": path,
        "boats": n_boats,
        "steps": n_steps,
        "start_step": start_step,
        "load_s": round(load_s, 3),
        "compile_s": round(compile_s, 3),
        "run_s": round(wall, 3),
        "boat_steps_per_s": (n_boats * n_steps / wall) if wall > 0 else float("nan"),
        "device": jax.devices()[0].device_kind,
        "devices": n_dev,
    }
    if buffered:
        summary["lod_overflow"] = overflow
        if overflow and not quiet:
            print(
                f"wavejax: {overflow} boat-steps ran a cheaper path than their LOD tier (the "
                f"buffers hold {config.lod_capacity} full-physics and "
                f"{config.lod_triangle_capacity} triangle boats): raise lod.capacity / "
                "lod.triangle_capacity",
                file=sys.stderr,
            )
    if out:
        cfg = dict(
            info["config"],
            resolved={
                "boats": n_boats,
                "steps": n_steps,
                "start_step": start_step,
                "dt": info["dt"],
                "scenario_file": info["file"],
                **info.get("resolved", {}),
            },
        )
        trajectory.save_trajectory(out, arrays, cfg)
        summary["out"] = out
    if save_state:
        if mesh is not None:
            state = jax.device_get(shard.unpad(state, n_boats))
        trajectory.save_state(save_state, state, {"step": start_step + n_steps, "scenario": path})
        summary["state"] = save_state
    if not quiet:
        print(json.dumps(summary))
    return summary


# Compiled chunk runners of earlier runs in this process, keyed by the static config and the
# shapes of (params, state): a resumed run, or a second run of the same scenario, reuses them
# instead of compiling again (the same executable also keeps a resumed run bit-exact).
_RUNNERS: dict = {}


def _runner_cache(config, params, state) -> dict:
    import jax

    leaves, treedef = jax.tree_util.tree_flatten((params, state))
    try:
        key = (
            config,
            treedef,
            tuple((x.shape, str(x.dtype), bool(getattr(x, "weak_type", False))) for x in leaves),
        )
        hash(key)
    except TypeError:  # an unhashable static field: no sharing
        return {}
    if len(_RUNNERS) > 8:
        _RUNNERS.clear()
    return _RUNNERS.setdefault(key, {})


class RunArgumentError(ValueError):
    """A ``wavejax run`` argument out of its rule (``--steps`` or ``--chunk`` below 1)."""


class DeviceCountError(ValueError):
    """``--devices`` asks for more devices than are present, or fewer than 1."""


def _device_count(devices: int | None) -> int:
    import jax

    n = len(jax.devices())
    if devices is None:
        return n
    if not 1 <= int(devices) <= n:
        raise DeviceCountError(f"--devices {devices}: {n} device(s) present")
    return int(devices)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wavejax", description="Batched boats on a Gerstner sea.")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="simulate a scenario and write its trajectory")
    r.add_argument("scenario")
    r.add_argument(
        "--steps", type=int, default=None, help="steps to run (>= 1; default: the scenario's steps)"
    )
    r.add_argument("--boats", type=int, default=None, help="rescale the scenario's fleet")
    r.add_argument("--out", default=None, help="trajectory .npz (written to exactly this path)")
    r.add_argument(
        "--save-state", default=None, metavar="FILE", help="write the final state to exactly FILE"
    )
    r.add_argument(
        "--resume",
        default=None,
        metavar="FILE",
        help="continue from a state written by --save-state (FILE, else FILE.npz)",
    )
    r.add_argument("--chunk", type=int, default=100, help="steps per compiled chunk")
    r.add_argument("--no-progress", action="store_true")
    r.add_argument(
        "--devices",
        type=int,
        default=None,
        help="shard the fleet over this many devices (default: every device present)",
    )
    r.add_argument(
        "--older-cpu-emitters",
        action="store_true",
        help="XLA:CPU's older fusion emitters (faster for the fleets measured, much "
        "slower for a standalone finite-difference sampler: docs/benchmarks.md)",
    )
    _add_tune_parser(sub)
    _add_render_view_parsers(sub)
    _add_train_env_parser(sub)
    args = p.parse_args(argv)
    if getattr(args, "older_cpu_emitters", False):
        from wavejax import xla_setup

        # before JAX starts (wavejax/xla_setup.py says when it is not applied)
        if not xla_setup.prefer_older_cpu_emitters():
            print(
                "wavejax: --older-cpu-emitters not applied (see wavejax/xla_setup.py)",
                file=sys.stderr,
            )
    from wavejax.io.config import ConfigError

    try:
        if args.cmd == "run":
            run_scenario(
                args.scenario,
                args.steps,
                args.boats,
                args.out or "trajectory.npz",
                args.save_state,
                args.resume,
                args.chunk,
                not args.no_progress,
                devices=args.devices,
            )
        elif args.cmd == "tune":
            tune_file(args.tune, args.steps, args.out, not args.no_progress)
        elif args.cmd == "train-env":
            train_env_file(
                args.env,
                args.timesteps,
                args.num_envs,
                args.seed,
                args.out,
                args.eval_episodes,
                not args.no_progress,
            )
        elif args.cmd in ("render", "view"):
            return _render_view(args)
    except ConfigError as exc:
        print(f"wavejax: {exc}", file=sys.stderr)
        return 2
    except (DeviceCountError, RunArgumentError) as exc:
        print(f"wavejax: {exc}", file=sys.stderr)
        return 2
    return 0


# ----------------------------------------------------------------------------- render, view


def _add_render_view_parsers(sub) -> None:
    r = sub.add_parser("render", help="render a trajectory to a video (.mp4, .gif) and/or plots")
    r.add_argument("trajectory", help="a trajectory .npz written by `wavejax run`")
    r.add_argument(
        "--out",
        default=None,
        help="video file, .mp4 or .gif (default: TRAJECTORY.mp4 unless --plots only)",
    )
    r.add_argument("--plots", default=None, metavar="DIR", help="also write the PNG plots here")
    r.add_argument("--view", default="both", choices=("both", "top", "chase"))
    r.add_argument("--boat", type=int, default=None, help="chase-camera boat (default: player)")
    r.add_argument("--stride", type=int, default=1, help="keep every K-th step")
    r.add_argument("--fps", type=float, default=None, help="default: the trajectory's rate")
    r.add_argument("--start", type=int, default=0)
    r.add_argument("--stop", type=int, default=None)
    r.add_argument("--size", type=int, nargs=2, default=None, metavar=("W", "H"))
    r.add_argument("--scenario", default=None, help="the scenario file (for relative paths)")
    r.add_argument("--profile", default=None, help="override the wave profile (.yaml/.asset)")
    r.add_argument("--no-progress", action="store_true")
    v = sub.add_parser("view", help="play a trajectory in 3D in the browser (localhost)")
    v.add_argument("trajectory")
    v.add_argument("--port", type=int, default=8765)
    v.add_argument("--host", default="127.0.0.1")
    v.add_argument("--open", action="store_true", help="open the page in the default browser")
    v.add_argument("--scenario", default=None, help="the scenario file (for relative paths)")
    v.add_argument("--profile", default=None, help="override the wave profile (.yaml/.asset)")


def _render_view(args) -> int:
    import os

    if not os.path.exists(args.trajectory):
        print(f"wavejax: {args.trajectory}: file not found", file=sys.stderr)
        return 2
    if args.cmd == "view":
        from wavejax import viewer

        viewer.serve(
            args.trajectory,
            port=args.port,
            host=args.host,
            open_browser=args.open,
            scenario=args.scenario,
            profile=args.profile,
        )
        return 0
    from wavejax import render, viz

    run = viz.load_run(args.trajectory, scenario_file=args.scenario, profile=args.profile)
    summary: dict = {"trajectory": args.trajectory}
    if args.plots:
        summary["plots"] = viz.plot_all(run, args.plots)
    out = args.out
    if out is None and not args.plots:
        out = os.path.splitext(args.trajectory)[0] + ".mp4"
    if out:
        summary.update(
            render.render_video(
                run,
                out,
                view=args.view,
                size=args.size,
                boat=args.boat,
                stride=args.stride,
                fps=args.fps,
                start=args.start,
                stop=args.stop,
                progress=not args.no_progress,
            )
        )
    print(json.dumps(summary))
    return 0


# ----------------------------------------------------------------------------- wavejax tune


def _add_tune_parser(sub) -> None:
    t = sub.add_parser("tune", help="tune BoatStats to designer targets by gradient descent")
    t.add_argument("tune", help="a tune file (see docs/tune.md), e.g. configs/tune/example.yaml")
    t.add_argument("--steps", type=int, default=None, help="optimiser steps (default: the file's)")
    t.add_argument("--out", default=None, help="output folder (default: the file's output.dir)")
    t.add_argument("--no-progress", action="store_true")


def tune_file(
    path: str,
    steps: int | None = None,
    out: str | None = None,
    progress: bool = True,
    quiet: bool = False,
) -> dict:
    """``wavejax tune TUNE.yaml``: tune, then write the tuned boat YAML, report.md, report.json
    and loss.png; prints and returns a JSON summary."""
    import jax

    from wavejax import tune
    from wavejax.io import config as cfgio

    data = cfgio.read_yaml(path)
    if data.get("dtype") == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    job = tune.load_tune_file(path, steps=steps, out_dir=out)
    return tune.run_job(job, progress=progress, quiet=quiet)


# ----------------------------------------------------------------------------- wavejax train-env


def _add_train_env_parser(sub) -> None:
    t = sub.add_parser(
        "train-env",
        help="train a learned driver with Brax PPO (docs/env.md) and "
        "compare it with the PD NPC driver",
    )
    t.add_argument("env", help="an env file, e.g. configs/env/waypoint.yaml")
    t.add_argument("--timesteps", type=int, default=None, help="env steps (default: the file's)")
    t.add_argument("--num-envs", type=int, default=None)
    t.add_argument("--seed", type=int, default=None)
    t.add_argument("--out", default=None, help="output folder (default: runs/<file name>)")
    t.add_argument(
        "--eval-episodes",
        type=int,
        default=None,
        help="evaluation episodes per driver (default: the file's; 0: none)",
    )
    t.add_argument("--no-progress", action="store_true")


def train_env_file(
    path: str,
    timesteps: int | None = None,
    num_envs: int | None = None,
    seed: int | None = None,
    out: str | None = None,
    eval_episodes: int | None = None,
    progress: bool = True,
    quiet: bool = False,
) -> dict:
    """``wavejax train-env ENV.yaml``: see :func:`wavejax.env.train_file`."""
    from wavejax import env as wenv

    return wenv.train_file(path, timesteps, num_envs, seed, out, eval_episodes, progress, quiet)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
