# The player boat: gravity_multiplier 3 (less airtime over waves) and slamming off, as the document.
mass: 800
size: [2.2, 1.0, 4.5]
inertia: [1.77, 2.09, 0.49]
probe_preset: square8
hull_depth: 1.0
gravity_multiplier: 3.0
scale_forces_with_mass: true
buoyancy_force: 45.0           # N/kg: at gm 3 it rests 65 % submerged
vertical_drag: 6.0
exit_drag: 1.0
slamming_threshold: 0.0        # slamming off (the document sets both to zero)
slamming_ramp_speed: 0.0
wave_push_mode: per_probe
velocity_mode: relative
wave_push_smoothing_frames: 4
wave_push_damping_speed: 8.0
drag_mode: linear
forward_drag: 0.6
lateral_drag: 2.5
tilt_drag: 4.0
yaw_drag: 2.5
filters: [capsizing_prevention, clamp_forces]
capsizing_min_angle: 20
capsizing_max_angle: 60
capsizing_spring: 15.0
capsizing_damper: 4.0
max_force: 400000
max_torque: 200000
thrust_force: 7200
reverse_thrust: 0.5
acceleration_boost: 3000
rudder_torque: 3.0
throttle_turn_boost: 0.6
planing_torque: 0.4
banking_torque: 0.5
stick_dead_zone: 0.15
full_throttle_input_angle: 30
full_turning_input_angle: 60
props:
  - {input: throttle, mode: continuous_spin, spin_speed: 1800, spin_ramp_up: 2, spin_ramp_down: 1, idle_turn_spin: 0.2}
  - {input: turning, mode: target_angle, max_angle: 30, angle_speed: 8}
