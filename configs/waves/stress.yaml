# A steep sea for stress tests: unclamped steepness would loop the crests; clamping scales Q.
amplitude_multiplier: 1.0
steepness_multiplier: 1.6
steepness_clamping: true
layers:
  - {wavelength: 50, amplitude: 2.5, steepness: 0.9, direction: 10}
  - {wavelength: 24, amplitude: 1.2, steepness: 0.9, direction: 40}
  - {wavelength: 11, amplitude: 0.45, steepness: 0.8, direction: -60}
  - {wavelength: 7, amplitude: 0.3, steepness: 0.8, direction: 120}
  - {wavelength: 90, amplitude: 0.8, steepness: 0.3, direction: 0, mode: radial, origin: [400, -300]}
