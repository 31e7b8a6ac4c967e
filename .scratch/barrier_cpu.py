import sys; sys.path.insert(0,'bench'); sys.path.insert(0,'.')
import jax, run as R
from wavejax import fleet
config, params, state, _ = R.build_fleet("work_unit", 64)
txt = jax.jit(lambda p, s: fleet.rollout(config, p, s, 2, outputs=R.OUTPUTS)).lower(params, state).compile().as_text()
print("opt-barrier in optimized CPU HLO:", txt.count("opt-barrier"))
txt0 = jax.jit(lambda p, s: fleet.rollout(config, p, s, 2, outputs=R.OUTPUTS)).lower(params, state).as_text()
print("in lowered:", txt0.count("optimization_barrier"))
