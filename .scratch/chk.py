import sys; sys.path.insert(0,'tests'); sys.path.insert(0,'.')
import jax; jax.config.update("jax_enable_x64", True)
import numpy as np
from test_waves import *
rng = np.random.default_rng(0)
steep = [dict(MIXED[i], steepness=1.5) for i in (0, 1, 2, 4)]
lay = waves.effective_layers(waves.make_profile(steep)); L = np_from(lay)
xz, t = points(rng, 500); root = np_root(L, xz, t)[0]
e=[]
for steps in (1,2):
    cfg = waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT, exact_iterations=steps)
    p = np.asarray(waves.surface_point(lay, xz, t, cfg)); e.append(np.linalg.norm(p-root,axis=-1))
    print(steps, np.max(np.abs(p-np_chebyshev(L,xz,t,steps))))
sc=np.sum(np.abs(L["qa"])); print("scale", sc, "e1 max", e[0].max(), "e2 max", e[1].max(), "ratio max", np.max(e[1]*sc**2/e[0]**3))
# newton instead
q = np_query(L, xz, t); p = np_iterate(L, xz, t, 1)[0]; x,_,jac,*_ = np_terms(L,p,t); pn = p - np.linalg.solve(jac,(x-q)[...,None])[...,0]
print("newton e1", np.linalg.norm(pn-root,axis=-1).max())
