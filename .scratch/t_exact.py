import sys, time; sys.path.insert(0,'bench'); sys.path.insert(0,'.')
import jax, jax.numpy as jnp, numpy as np
import run as R
from wavejax import waves
M = int(sys.argv[1]) if len(sys.argv) > 1 else 32768
layers, xz, t, dt = R.accuracy_setup(M)
for name, kw in [("exact1", dict(height_mode=1, exact_iterations=1, normal_mode=1)),
                 ("exact2", dict(height_mode=1, exact_iterations=2, normal_mode=1)),
                 ("fd5", dict(height_mode=0, height_iterations=5, normal_mode=0, normal_sample_offset=0.005))]:
    cfg = waves.SamplingConfig(**kw)
    f = jax.jit(lambda ly, p, tt, cfg=cfg: waves.sample(ly, p, tt, cfg, dt))
    jax.block_until_ready(f(layers, xz, t))
    best = 1e9
    for _ in range(15):
        t0 = time.perf_counter(); jax.block_until_ready(f(layers, xz, t)); best = min(best, time.perf_counter() - t0)
    print(name, f"{best*1e3:.2f} ms", f"{M/best:.3g}/s")
