import sys, re; sys.path.insert(0,'bench'); sys.path.insert(0,'.')
import jax
import run as R
from wavejax import waves
layers, xz, t, dt = R.accuracy_setup(32768)
n = int(sys.argv[1]) if len(sys.argv) > 1 else 1
cfg = waves.SamplingConfig(height_mode=1, exact_iterations=n, normal_mode=1)
txt = jax.jit(lambda ly, p, tt: waves.sample(ly, p, tt, cfg, dt)).lower(layers, xz, t).compile().as_text()
comps = re.split(r"\n(?=\S)", txt)
for c in comps:
    m = re.match(r"(%?[\w.\-]+)", c)
    nins = c.count("\n")
    if nins > 100:
        print(m.group(1) if m else "?", nins, "multiply", c.count(" multiply("), "round", c.count("round-nearest"))
print("fusion calls in entry:", len(re.findall(r"= \S+ fusion\(", comps[-1])))
print("----")
entry = [c for c in comps if c.startswith("ENTRY")][0]
for line in entry.split("\n"):
    if "fusion(" in line or "conditional(" in line:
        print(line.strip()[:220])
