"""The MuJoCo peer: MuJoCo's own C engine stepping N free boxes in its fluid model.

What one boat-step is here: one MuJoCo step of one free box (the work unit's hull: 2 × 1 × 4 m,
1,000 kg, its diagonal inertia) in a medium of water's density and viscosity, so MuJoCo's
inertia-box fluid model (the only one MJX has, see LIBRARY-NOTES.md) computes drag and buoyancy
forces on it every step; gravity on; contacts off (the work unit has no collisions); Euler
integrator, dt = 0.02 s. That is MuJoCo's cheapest honest analogue of the work unit: it has
no wave surface, no probes and no controllers, so it does far less work per boat-step than
wavejax (no 1,024 sin/cos per boat-step); read the ratio as "how close a batched JAX program of
the richer model comes to a C rigid-body engine".

Batching, the choice and why: ``mujoco.rollout`` runs ``nbatch`` independent trajectories over
a thread pool (one ``MjData`` per thread). A model with one box and ``nbatch = N`` pays MuJoCo's
fixed per-step cost (``mj_step``'s pipeline of ~40 stages, each touching the whole model) once
per boat; a model with ``B`` boxes and ``nbatch = N / B`` shares it between ``B`` boats.
:func:`bench` uses ``B = boxes_per_model`` (default 64, measured best on the 2-core CPU at 4,096
boats; see docs/benchmarks.md) with ``nbatch = ceil(N / B)`` and all threads (the CPUs this
process may run on). Free bodies without contacts are independent, so the B boxes of a model
cost what B separate models would, minus the fixed cost. ``rollout`` writes the full physics
state of every step into its output array; it is reused between calls and the steps are run in
chunks so that array stays under ``max_buffer_bytes``.

    python bench/mujoco_peer.py --sizes 1000 4096 [--boxes-per-model 1 16 64 256]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from typing import Any

import numpy as np

HALF = (1.0, 0.5, 2.0)  # m, the work unit hull's half size
MASS = 1000.0  # kg
DT = 0.02


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def model_xml(
    boxes: int, dt: float = DT, density: float = 1000.0, viscosity: float = 0.0009
) -> str:
    """An MJCF model of ``boxes`` free boxes in a fluid medium, contacts off."""
    hx, hy, hz = HALF
    ix = MASS * (hy * hy + hz * hz) * 4 / 12
    iy = MASS * (hx * hx + hz * hz) * 4 / 12
    iz = MASS * (hx * hx + hy * hy) * 4 / 12
    side = int(math.ceil(math.sqrt(boxes)))
    bodies = []
    for i in range(boxes):
        x, z = 6.0 * (i % side), 6.0 * (i // side)
        bodies.append(
            f'<body pos="{x} {z} 0"><freejoint/>'
            f'<inertial pos="0 0 0" mass="{MASS}" diaginertia="{ix} {iy} {iz}"/>'
            f'<geom type="box" size="{hx} {hz} {hy}" contype="0" conaffinity="0"/></body>'
        )
    # MuJoCo's +Z is up: the box's long axis (the hull's z) lies along MuJoCo's y.
    return (
        f'<mujoco><option timestep="{dt}" density="{density}" viscosity="{viscosity}" '
        f'integrator="Euler"><flag contact="disable"/></option>'
        f"<worldbody>{''.join(bodies)}</worldbody></mujoco>"
    )


def make(n: int, boxes_per_model: int = 64, seed: int = 0):
    """``(model, nbatch, initial_state [nbatch, nstate])`` for ``n`` boxes."""
    import mujoco

    b = max(1, min(boxes_per_model, n))
    nbatch = int(math.ceil(n / b))
    model = mujoco.MjModel.from_xml_string(model_xml(b))
    data = mujoco.MjData(model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(model, spec)
    rng = np.random.default_rng(seed)
    init = np.empty((nbatch, nstate))
    for i in range(nbatch):
        mujoco.mj_resetData(model, data)
        data.qvel[:] = rng.normal(0, 1.0, model.nv)  # moving, so the fluid forces act
        mujoco.mj_getState(model, data, init[i], spec)
    return model, nbatch, init, b


def bench(
    n: int,
    steps: int,
    repeats: int = 5,
    boxes_per_model: int = 64,
    nthread: int | None = None,
    max_buffer_bytes: int = 256 << 20,
) -> dict[str, Any]:
    """Boat-steps per second of MuJoCo stepping ``n`` boxes for ``steps`` steps per timed call
    (median of ``repeats`` after one warm-up call)."""
    import mujoco
    from mujoco import rollout

    nthread = nthread or _cpus()
    model, nbatch, init, b = make(n, boxes_per_model)
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    nstate = init.shape[1]
    chunk = int(max(1, min(steps, max_buffer_bytes // (8 * nbatch * nstate))))
    buf = np.empty((nbatch, chunk, nstate))
    last = np.empty_like(init)

    with rollout.Rollout(nthread=nthread) as ro:

        def call():
            start = init
            done = 0
            while done < steps:
                k = min(chunk, steps - done)
                out = buf if k == chunk else np.empty((nbatch, k, nstate))
                ro.rollout(model, datas, start, nstep=k, state=out)
                np.copyto(last, out[:, -1])
                start = last
                done += k
            return last

        call()  # warm-up
        times, cpu = [], 0.0
        for _ in range(max(1, repeats)):
            c0 = time.process_time()
            t0 = time.perf_counter()
            call()
            times.append(time.perf_counter() - t0)
            cpu += time.process_time() - c0
        final = call()
    med = statistics.median(times)
    # the time stamp of the last state advanced by steps · dt (the rollout ran)
    t_adv = float(final[0, 0] - init[0, 0])
    return {
        "median_s": med,
        "min_s": min(times),
        "repeats": len(times),
        "steps": steps,
        "boat_steps_per_s": nbatch * b * steps / med,
        "boxes_per_model": b,
        "nbatch": nbatch,
        "nthread": nthread,
        "simulated_boxes": nbatch * b,
        "time_advanced_s": t_adv,
        "finite": bool(np.all(np.isfinite(final))),
        "cpu_s_per_call": cpu / len(times),
        "cores_busy": cpu / sum(times),
        "mujoco": mujoco.__version__,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="MuJoCo peer: N free boxes in the fluid model")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 4096])
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--boxes-per-model", type=int, nargs="+", default=[64])
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()}")
    for n in args.sizes:
        for b in args.boxes_per_model:
            r = bench(n, args.steps, args.repeats, b)
            print(
                f"N={n:>8} B={r['boxes_per_model']:>4} nbatch={r['nbatch']:>6}: "
                f"{r['boat_steps_per_s']:.3e} boat-steps/s ({r['median_s'] * 1e3:.1f} ms / "
                f"{args.steps} steps)"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
