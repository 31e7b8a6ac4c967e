# The reference wave profile (SPEC §3.4; the design document's ReferenceWaveProfile).
# Layers 0-3 are the sea the player sees; 4-7 are the WaveTweener's reserve slots, held at
# MIN_AMPLITUDE (0.012 m) until a crossfade fills them. Directions in degrees (0 = +Z, 90 = +X).
# The same numbers as wavejax.waves.REFERENCE_LAYERS (tests/test_waves.py checks they agree).
wavelength_multiplier: 1.0
amplitude_multiplier: 1.0
steepness_multiplier: 1.0
wavelength_curve: 1.0        # curves over the normalised layer index i / 7; a number is a constant
amplitude_curve: 1.0
steepness_curve: 1.0
steepness_clamping: true     # scale every Q so that sum(Q k A) <= 0.95 (no crest looping)
position_offset: [0.0, 0.0]  # m; the surface is sampled at p - (offset + offset_velocity * t)
offset_velocity: [0.0, 0.0]  # m/s
layers:
  - {name: major direction,   wavelength: 60.0, amplitude: 2.0,   steepness: 0.5, direction: 0.0,   mode: directional, enabled: true}
  - {name: interference wave, wavelength: 30.0, amplitude: 1.0,   steepness: 0.5, direction: 20.0,  mode: directional, enabled: true}
  - {name: ripples wave 1,    wavelength: 8.0,  amplitude: 0.25,  steepness: 0.5, direction: 90.0,  mode: directional, enabled: true}
  - {name: ripples wave 2,    wavelength: 6.0,  amplitude: 0.3,   steepness: 0.5, direction: 150.0, mode: directional, enabled: true}
  - {name: lerp 1,            wavelength: 60.0, amplitude: 0.012, steepness: 0.5, direction: 0.0,   mode: directional, enabled: true}
  - {name: lerp 2,            wavelength: 30.0, amplitude: 0.012, steepness: 0.5, direction: 20.0,  mode: directional, enabled: true}
  - {name: lerp 3,            wavelength: 8.0,  amplitude: 0.012, steepness: 0.5, direction: 90.0,  mode: directional, enabled: true}
  - {name: lerp 4,            wavelength: 6.0,  amplitude: 0.012, steepness: 0.5, direction: 150.0, mode: directional, enabled: true}
