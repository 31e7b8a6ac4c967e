# A stress sea: amplitude 2.5x the reference with steep crests (steepness clamping keeps the
# surface one-to-one), exact heights, analytic normals; boats drift and collide, no navigation.
name: stress_sea
dt: 0.02
steps: 1500
seed: 2
sea:
  profile: waves/stress.yaml
  height_mode: exact
  normal_mode: analytic
  ocean_max_amplitude: 2.5
boat_types: {npc: boats/npc.yaml, player: boats/player.yaml}
routes:
  line: {waypoints: [[-100, 0], [100, 0]], ping_pong: true}
collisions: true
boats:
  - type: player
    position: [0, 0, 0]
    inputs: {throttle: [[0, 1.0]], turning: [[0, 0.3]]}
  - type: npc
    count: 200
    spawn: {center: [0, 0, 0], radius: 120}
    route: line
  - type: npc
    count: 56
    spawn: {center: [0, 0, 60], radius: 40}
    driver: none
