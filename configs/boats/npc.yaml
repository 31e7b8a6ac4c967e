# An NPC boat: a 2 m x 1 m x 4 m hull of 1000 kg, force parameters per kg (scale_forces_with_mass).
# Top speed (linear drag): thrust_force / (forward_drag * mass) = 6000 / (0.5 * 1000) = 12 m/s.
mass: 1000
size: [2.0, 1.0, 4.0]
inertia: [1.4167, 1.6667, 0.4167]
center_of_mass: [0.0, 0.0, 0.0]
probe_preset: square8
probe_height: 0.0
hull_depth: 1.0
draft: 0.0
gravity_multiplier: 1.0
scale_forces_with_mass: true
buoyancy_force: 19.62          # N/kg: rests half-submerged at gravity_multiplier 1
vertical_drag: 4.0
exit_drag: 1.0
slamming_threshold: 2.0
slamming_ramp_speed: 6.0
slamming_power: 1.5
wave_push_mode: per_probe
velocity_mode: absolute
wave_backside_mode: positive_force
wave_push_smoothing_frames: 4
wave_push_min_magnitude: 0.0
wave_push_strength: 1.0
wave_push_damping_speed: 8.0
drag_mode: linear
forward_drag: 0.5
lateral_drag: 2.0
scale_drag_with_submersion: true
tilt_drag: 3.0
yaw_drag: 2.0
filters: [capsizing_prevention]
capsizing_min_angle: 25
capsizing_max_angle: 70
capsizing_spring: 12.0
capsizing_damper: 3.0
thrust_force: 6000
reverse_thrust: 0.4
acceleration_boost: 2000
rudder_torque: 2.5
planing_torque: 0.3
banking_torque: 0.4
arrival_radius: 12
detection_radius: 60
escape_radius: 120
max_chase_radius: 300
chase_cooldown: 5
full_angle: 45
slowdown_distance: 40
min_turning_throttle: 0.35
fallback_move_speed: 8
fallback_turn_speed: 90
props:
  - {input: throttle, mode: continuous_spin, spin_speed: 1440, spin_ramp_up: 2, spin_ramp_down: 1}
  - {input: turning, mode: target_angle, max_angle: 35, angle_speed: 6}
