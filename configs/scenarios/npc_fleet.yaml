# The main job: 1,000 NPC boats on three routes around a harbour of rocks, a player boat driven by
# a recorded input track, chases when the player comes near, LOD by distance to the player.
name: npc_fleet
dt: 0.02
steps: 1500            # 30 s of simulated time
seed: 0
sea:
  profile: waves/reference.yaml
  height_iterations: 3
  normal_mode: finite_difference
  ocean_max_amplitude: 1.0
  ocean_influence_radius: 60
  amplitude_blend_speed: 0.5
  influence_areas:
    - {shape: sphere, center: [0, 0, -150], radius: 40, target_amplitude: 0.2}
boat_types: {player: boats/player.yaml, npc: boats/npc.yaml}
routes:
  loop: {waypoints: [[-150, -60], [150, -60], [150, 140], [-150, 140]], ping_pong: false}
  west: {waypoints: [[-260, -200], [-260, 200]], ping_pong: true}
  east: {waypoints: [[260, 200], [260, -200], [60, -220]], ping_pong: true}
obstacles:
  - {shape: sphere, center: [0, 0, 40], radius: 18}
  - {shape: box, center: [-120, 0, 40], size: [30, 6, 12], yaw: 30}
  - {shape: capsule, a: [120, 0, 20], b: [160, 0, 60], radius: 6}
applier: manual
collisions: true
lod: {reference: 0, distances: [120, 300], hysteresis: 10, capacity: 350, triangle_capacity: 800}
player: 0
boats:
  - type: player
    position: [0, 0, -120]
    yaw: 0
    driver: input
    inputs:
      throttle: [[0, 1.0], [20, 0.6]]
      turning: [[0, 0.0], [4, 0.4], [9, 0.0], [14, -0.3], [22, 0.0]]
  - type: npc
    count: 400
    spawn: {center: [0, 0, 40], radius: 260}
    route: loop
    chase_target: 0
  - type: npc
    count: 300
    spawn: {center: [-260, 0, 0], radius: 120}
    route: west
    chase_target: 0
  - type: npc
    count: 299
    spawn: {center: [240, 0, 0], radius: 140}
    route: east
