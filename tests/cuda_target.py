"""Lowering for CUDA on a machine without a GPU (the kernels' lowering tests).

jax 0.11's Pallas Triton lowering reads the target GPU from the default device, and with none it
refuses ("No supported GPU devices found, please specify an abstract GPU device"); it reads an
abstract mesh's ``AbstractDevice`` first. So the tests trace and lower inside
:func:`abstract_gpu`: one explicit axis of size 1 on an abstract H100 (the card the benchmarks
target). jax 0.10 lowers without it and ignores it.
"""

from __future__ import annotations

import contextlib

import jax

DEVICE_KIND = "NVIDIA H100 80GB HBM3"


@contextlib.contextmanager
def abstract_gpu():
    """A context in which ``jit(...).trace(...).lower(lowering_platforms=("cuda",))`` targets
    an abstract H100 (trace inside it too: the mesh is read when tracing)."""
    shd = jax.sharding
    device = shd.AbstractDevice(device_kind=DEVICE_KIND, num_cores=132, platform="gpu")
    mesh = shd.AbstractMesh((1,), ("gpu",), (shd.AxisType.Explicit,), abstract_device=device)
    with shd.use_abstract_mesh(mesh):
        yield
