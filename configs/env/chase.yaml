# Chase (wavejax.env, docs/env.md): catch the player boat, which drives a recorded input track
# (about 9 m/s, weaving). The learner is an NPC hull whose chase_target is the player; its
# detection and escape radii are wide so that the PD baseline chases from the start.
# Train: wavejax train-env configs/env/chase.yaml --out runs/chase
task: chase
dt: 0.02
seed: 0
sea: {profile: waves/reference.yaml, height_iterations: 3, ocean_max_amplitude: 0.6}
boat_types: {npc: boats/npc.yaml, player: boats/player.yaml}
collisions: true
boats:
  - type: npc
    position: [0, 0, 0]
    yaw: 0
    chase_target: 1
    overrides: {detection_radius: 10000, escape_radius: 10000, max_chase_radius: 10000,
                chase_cooldown: 0}
  - type: player
    position: [0, 0, 60]
    yaw: 0
    inputs:
      throttle: [[0, 0.6]]
      turning: [[0, 0.0], [4, 0.5], [7, 0.0], [12, -0.5], [16, 0.0], [22, 0.4], [25, 0.0]]
env:
  boat: 0
  substeps: 5
  episode_length: 400    # 40 s
  spawn: {radius: 15, yaw_jitter: 60}
  sea_offset: 240
  sea_random: true
  catch_radius: 8
  arena_radius: 600
  reward: {progress: 0.1, catch: 10.0, time: 0.01, hit: 1.0, fail: 5.0}
train:
  num_timesteps: 5000000
  num_envs: 512
  batch_size: 256
  num_minibatches: 16
  unroll_length: 20
  num_updates_per_batch: 4
  learning_rate: 0.0003
  entropy_cost: 0.001
  discounting: 0.98
  num_evals: 20
  num_eval_envs: 128
  num_resets_per_eval: 1
  policy_hidden_layer_sizes: [64, 64]
  value_hidden_layer_sizes: [128, 128]
eval: {episodes: 64, seed: 1}
