# The longer CPU training run of docs/env.md: the CI course (three waypoints over 90 m past one
# rock, the cheap hull of ci.yaml, low reference sea) with 25 s episodes, so a lap (about 14 s for
# the PD driver) fits, and a small time cost. Collision response is off (contacts still count as
# hits and cost `hit`), as in ci.yaml: the figures report obstacle hits, not bounces.
# Train: wavejax train-env configs/env/waypoint_cpu.yaml --out out/waypoint_cpu   (about 9 min wall on the shared 2-core CPU)
task: waypoint
dt: 0.02
seed: 0
sea: {profile: waves/reference.yaml, height_iterations: 1, normal_mode: analytic,
      ocean_max_amplitude: 0.3}
boat_types: {npc: boats/npc.yaml}
routes:
  course: {waypoints: [[0, 40], [30, 60], [0, 80]], ping_pong: false}
obstacles:
  - {shape: sphere, center: [15, 0, 45], radius: 4}
collisions: false
navigation: false
boats:
  - type: npc
    position: [0, 0, 0]
    yaw: 0
    route: course
    overrides: {probe_preset: cross, wave_push_mode: "off", filters: [],
                props: [{input: throttle}], slamming_ramp_speed: 0.0}
env:
  boat: 0
  substeps: 5
  episode_length: 250    # env steps (25 s)
  spawn: {radius: 5, yaw_jitter: 30}
  sea_offset: 100
  reward: {progress: 0.1, waypoint: 1.0, lap: 5.0, time: 0.01, hit: 2.0, fail: 5.0}
train:
  num_timesteps: 1638400  # 20 epochs of 8 training steps of 10,240 env steps
  num_envs: 128
  batch_size: 128
  num_minibatches: 4
  unroll_length: 20
  num_updates_per_batch: 4
  learning_rate: 0.001
  entropy_cost: 0.001
  discounting: 0.98
  num_evals: 21          # 20 progress-bar updates (new random starts after each)
  num_resets_per_eval: 1
  run_evals: false
  policy_hidden_layer_sizes: [32, 32]
  value_hidden_layer_sizes: [64, 64]
eval: {episodes: 64, seed: 1}
