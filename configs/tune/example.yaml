# Worked example (docs/tune.md): tune the NPC boat to three designer targets at once.
#   wavejax tune configs/tune/example.yaml --out tune_out/example
# Paths are relative to this file, else to configs/.
name: example
boat: ../boats/npc.yaml            # the starting stats (12 m/s top speed by the closed form)
dtype: float32
dt: 0.02
free:                              # SPEC §14 keys, bounds in file units
  thrust_force: {min: 2000, max: 20000}
  rudder_torque: {min: 0.5, max: 8.0}
  buoyancy_force: {min: 10.0, max: 40.0}
bounds: project                    # or sigmoid
targets:
  - {kind: top_speed, value: 14.0, duration: 20, window: 2}          # m/s, full throttle, calm
  - {kind: turning_radius, value: 9.0, duration: 20, window: 4}      # m, full lock
  - {kind: resting_draft, value: 0.40, duration: 8, window: 2}       # m, probes below the water
# L-BFGS (per candidate, Armijo line search) meets all three to the rounding level in ~15 steps;
# adam also works: {name: adam, learning_rate: 0.05, schedule: cosine, final_fraction: 0.02}, 60 steps
optimizer: {name: lbfgs, learning_rate: 0.05}
steps: 20
output: {dir: example_out, boat: npc_tuned.yaml}
