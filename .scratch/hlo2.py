import sys, re; sys.path.insert(0,'bench'); sys.path.insert(0,'.')
import jax
import run as R
from wavejax import waves
layers, xz, t, dt = R.accuracy_setup(32768)
n = int(sys.argv[1]) if len(sys.argv) > 1 else 1
cfg = waves.SamplingConfig(height_mode=1, exact_iterations=n, normal_mode=1)
txt = jax.jit(lambda ly, p, tt: waves.sample(ly, p, tt, cfg, dt)).lower(layers, xz, t).compile().as_text()
comps = re.split(r"\n(?=\S)", txt)
sizes = {}
for c in comps:
    m = re.match(r"(%[\w.\-]+)", c)
    if m: sizes[m.group(1)] = (c.count("\n"), c.count("round-nearest"))
for c in comps:
    m = re.match(r"(%[\w.\-]+)", c)
    if not m or m.group(1).startswith("%fused"): continue
    lines = [l for l in c.split("\n") if "fusion(" in l and "32768" in l.split("=")[1][:40]]
    if not lines: continue
    print("==", m.group(1))
    for l in lines:
        name = l.strip().split(" = ")[0]; shape = l.split(" = ")[1].split(" fusion(")[0]
        callee = re.search(r"calls=(%[\w.\-]+)", l).group(1)
        ops = re.search(r"fusion\(([^)]*)\)", l).group(1)
        print(f"  {name:40s} {shape:30s} {sizes.get(callee)}  <- {ops[:120]}")
