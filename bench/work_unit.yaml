# The benchmark work unit (issue 8): one boat-step of this scenario is the unit every figure counts.
# Reference profile (8 layers), 8 probes (square8 over a 2 m x 4 m hull), height_iterations 3,
# finite-difference normals (0.5 m) and water velocity, per-probe wave push with the whole
# pipeline on, linear drags, angular drag, the capsizing filter, the manual applier, dt 0.02 s,
# NPC drivers on a route. bench/run.py rescales `count` with --boats and derives the variants.
dt: 0.02
steps: 100
seed: 0
sea:
  profile: ../configs/waves/reference.yaml
  height_iterations: 3
  height_mode: iterate
  normal_mode: finite_difference
  normal_sample_offset: 0.5
boat_types: {npc: work_unit_boat.yaml}
routes:
  square: {waypoints: [[-200, -200], [200, -200], [200, 200], [-200, 200]], ping_pong: false}
applier: manual
collisions: false
boats:
  - type: npc
    count: 4096
    spawn: {center: [0, 0, 0], radius: 300}
    route: square
