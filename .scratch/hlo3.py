import sys, re; sys.path.insert(0,'bench'); sys.path.insert(0,'.')
import jax, collections
import run as R, ab_sincos
from wavejax import waves
layers, xz, t, dt = R.accuracy_setup(32768)
mode = sys.argv[1]
kw = dict(exact1=dict(height_mode=1, exact_iterations=1, normal_mode=1), fd5=dict(height_mode=0, height_iterations=5, normal_mode=0, normal_sample_offset=0.005))[mode]
cfg = waves.SamplingConfig(**kw)
txt = jax.jit(lambda ly, p, tt: waves.sample(ly, p, tt, cfg, dt)).lower(layers, xz, t).compile().as_text()
comps = re.split(r"\n(?=\S)", txt)
tot = 0
for comp in comps:
    if comp.lstrip("%").startswith("fused"):
        ops = collections.Counter(m.group(1) for m in re.finditer(r"= \S+(?: \S+)*? ([a-z][\w-]*)\(", comp))
        n = sum(v for k, v in ops.items() if k not in ab_sincos._FREE)
        shape = re.search(r"ROOT %\S+ = (\S+)", comp).group(1)
        if "32768" in shape or "131072" in shape:
            tot += n
            print(comp.split()[0], shape, n, dict(ops.most_common(6)) if len(sys.argv) > 2 else "")
print("total per-point arithmetic", tot)
if len(sys.argv) > 3:
    for comp in comps:
        if comp.startswith("%" + sys.argv[3] + " "):
            print(comp[:12000])
