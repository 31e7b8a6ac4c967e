# Quickstart (notebooks/quickstart.ipynb): one player boat in the reference sea, driven by a short
# recorded input track: full throttle, a turn to port, then coasting.
name: quickstart
dt: 0.02
steps: 500             # 10 s of simulated time
seed: 0
sea:
  profile: waves/reference.yaml
  height_iterations: 4
boat_types: {player: boats/player.yaml}
player: 0
boats:
  - type: player
    position: [0, 0, 0]
    yaw: 0
    driver: input
    inputs:
      throttle: [[0, 1.0], [7, 0.0]]
      turning: [[0, 0.0], [3, -0.6], [5, 0.0]]
