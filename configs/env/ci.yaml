# The CI-size waypoint task (tests/test_env.py): a three-waypoint course of 90 m past one rock
# on a low reference sea, with a cheap hull (4 probes, no wave push, no filters, one prop, no
# collision response: obstacle contacts are still counted as hits). 10 s episodes.
# A PPO run of 60,000 env steps takes about 2 CPU-minutes and brings the untrained network's
# return (about -0.5) up to the PD NPC driver's (about 7.8).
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
  episode_length: 100
  spawn: {radius: 5, yaw_jitter: 30}
  sea_offset: 100
  reward: {progress: 0.1, waypoint: 1.0, lap: 5.0, time: 0.0, hit: 1.0, fail: 5.0}
train:
  num_timesteps: 60000
  num_envs: 64
  batch_size: 64
  num_minibatches: 4
  unroll_length: 10
  num_updates_per_batch: 4
  learning_rate: 0.001
  entropy_cost: 0.001
  discounting: 0.97
  num_evals: 3
  run_evals: false
  policy_hidden_layer_sizes: [32, 32]
  value_hidden_layer_sizes: [64, 64]
eval: {episodes: 128, seed: 0}  # = the test batch: the evaluation reuses its compiled step
