# A small harbour: calm-zone influence areas damp the sea near the quay; a player boat drives in
# from open water on a recorded track while a few NPCs ping-pong between the piers.
name: harbour
dt: 0.02
steps: 2000
seed: 1
sea:
  profile: waves/reference.yaml
  height_iterations: 4
  ocean_max_amplitude: 1.0
  ocean_strength: 1.0
  ocean_influence_radius: 40
  amplitude_blend_speed: 0.8
  influence_areas:
    - {shape: box, center: [0, 0, 0], size: [80, 10, 40], yaw: 0, target_amplitude: 0.1}
    - {shape: sphere, center: [-60, 0, 30], radius: 20, target_amplitude: 0.25}
    - {shape: capsule, a: [40, 0, 40], b: [80, 0, 40], radius: 10, target_amplitude: 0.3}
boat_types: {player: boats/player.yaml, npc: boats/npc.yaml}
routes:
  piers: {waypoints: [[-30, 10], [30, 10]], ping_pong: true}
  mouth: {waypoints: [[-20, -60], [20, -60], [0, -100]], ping_pong: false}
obstacles:
  - {shape: box, center: [0, 0, 28], size: [90, 4, 6], yaw: 0}       # the quay
  - {shape: box, center: [-46, 0, 0], size: [4, 4, 50], yaw: 0}      # west pier
  - {shape: box, center: [46, 0, 0], size: [4, 4, 50], yaw: 0}       # east pier
collisions: true
player: 0
boats:
  - type: player
    position: [0, 0, -160]
    yaw: 0
    inputs:
      throttle: [[0, 0.8], [20, 0.3], [30, 0.0]]
      turning: [[0, 0.0], [8, 0.2], [12, 0.0]]
  - type: npc
    count: 4
    spawn: {center: [0, 0, 10], radius: 15}
    route: piers
  - type: npc
    count: 6
    spawn: {center: [0, 0, -80], radius: 30}
    route: mouth
