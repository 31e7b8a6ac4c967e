# The work unit's boat: every stage of WaterForces on (the whole wave push pipeline included).
mass: 1000
size: [2.0, 1.0, 4.0]
probe_preset: square8
probe_half_size: [1.0, 2.0]
hull_depth: 1.0
scale_forces_with_mass: true
buoyancy_force: 19.62
vertical_drag: 4.0
exit_drag: 1.0
slamming_threshold: 2.0
slamming_ramp_speed: 6.0
slamming_power: 1.5
wave_push_mode: per_probe
velocity_mode: relative
wave_backside_mode: negative_force
wave_backside_multiplier: -0.5
wave_push_smoothing_frames: 4
wave_push_min_magnitude: 5.0
wave_push_clamp_direction: true
wave_push_clamp_magnitude: true
wave_push_clamp_falloff_frames: 8
wave_push_strength: 1.0
wave_push_angle_enabled: true
wave_push_angle_bands:
  - {dot_min: 0.5, dot_max: 1.0, multiplier: 1.2}
  - {dot_min: -1.0, dot_max: -0.5, multiplier: 0.6}
wave_push_angle_fallback_multiplier: 1.0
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
