# Waypoint racing (wavejax.env, docs/env.md): one NPC hull races a five-waypoint lap around two
# rocks on the reference sea at 60 % amplitude. The learner's inputs come from the policy; the
# PD baseline is the same boat driven by its own NPC driver (with the scenario's navigation grid).
# Train: wavejax train-env configs/env/waypoint.yaml --out runs/waypoint
task: waypoint
dt: 0.02
seed: 0
sea: {profile: waves/reference.yaml, height_iterations: 3, ocean_max_amplitude: 0.6}
boat_types: {npc: boats/npc.yaml}
routes:
  course: {waypoints: [[0, 60], [70, 110], [40, 190], [-40, 190], [-70, 110]], ping_pong: false}
obstacles:
  - {shape: sphere, center: [35, 0, 85], radius: 9}      # on the line from waypoint 0 to 1
  - {shape: box, center: [0, 0, 200], size: [14, 6, 8], yaw: 0}   # between waypoints 2 and 3
collisions: true
boats:
  - {type: npc, position: [0, 0, 0], yaw: 0, route: course}
env:
  boat: 0
  substeps: 5            # the action is held 5 fleet steps: control at 10 Hz
  episode_length: 600    # env steps (60 s)
  laps: 1
  spawn: {radius: 10, yaw_jitter: 45}
  sea_offset: 240        # m: a random wave phase per episode
  sea_random: true       # and a random sea direction, amplitudes jittered
  arena_radius: 400
  reward: {progress: 0.1, waypoint: 1.0, lap: 5.0, time: 0.01, hit: 1.0, fail: 5.0}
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
