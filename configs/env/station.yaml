# Station keeping (wavejax.env, docs/env.md): hold the route's single waypoint (the station) in
# the full reference sea; the start is up to 20 m away. The PD baseline is the NPC driver on a
# one-waypoint route (it circles the station).
# Train: wavejax train-env configs/env/station.yaml --out runs/station
task: station
dt: 0.02
seed: 0
sea: {profile: waves/reference.yaml, height_iterations: 3, ocean_max_amplitude: 1.0}
boat_types: {npc: boats/npc.yaml}
routes:
  station: {waypoints: [[0, 0]], ping_pong: false}
collisions: false
boats:
  - {type: npc, position: [0, 0, 0], yaw: 0, route: station}
env:
  boat: 0
  substeps: 5
  episode_length: 300    # 30 s
  spawn: {radius: 20, yaw_jitter: 180}
  sea_offset: 240
  sea_random: true
  station_scale: 5
  arena_radius: 200
  reward: {station: 1.0, action: 0.05, fail: 5.0}
train:
  num_timesteps: 3000000
  num_envs: 512
  batch_size: 256
  num_minibatches: 16
  unroll_length: 20
  num_updates_per_batch: 4
  learning_rate: 0.0003
  entropy_cost: 0.001
  discounting: 0.98
  num_evals: 15
  num_eval_envs: 128
  num_resets_per_eval: 1
  policy_hidden_layer_sizes: [64, 64]
  value_hidden_layer_sizes: [128, 128]
eval: {episodes: 64, seed: 1}
