# The document's ReferenceWaveProfile (SPEC §3.4): layers 0-3 are the waves the player sees,
# 4-7 the tweener's reserve slots at MIN_AMPLITUDE = 0.012.
wavelength_multiplier: 1.0
amplitude_multiplier: 1.0
steepness_multiplier: 1.0
steepness_clamping: true
position_offset: [0.0, 0.0]
offset_velocity: [0.0, 0.0]
layers:
  - {name: major direction, wavelength: 60, amplitude: 2.0, steepness: 0.5, direction: 0}
  - {name: interference wave, wavelength: 30, amplitude: 1.0, steepness: 0.5, direction: 20}
  - {name: ripples wave 1, wavelength: 8, amplitude: 0.25, steepness: 0.5, direction: 90}
  - {name: ripples wave 2, wavelength: 6, amplitude: 0.3, steepness: 0.5, direction: 150}
  - {name: lerp 1, wavelength: 60, amplitude: 0.012, steepness: 0.5, direction: 0}
  - {name: lerp 2, wavelength: 30, amplitude: 0.012, steepness: 0.5, direction: 20}
  - {name: lerp 3, wavelength: 8, amplitude: 0.012, steepness: 0.5, direction: 90}
  - {name: lerp 4, wavelength: 6, amplitude: 0.012, steepness: 0.5, direction: 150}
