episodes: 20
eval_seed: 1234
horizon: 300
controllers:
  runs: true
  pi: true
  nmpc: false
perturbations:
  - {kind: UA, values: [-30, 20]}
  - {kind: disturbance_magnitude, values: [0, 40]}
  - {kind: disturbance_window, values: [[120, 140]]}
  - {kind: noise_scale, values: [2]}
  - {kind: actuator_lag, values: [0.2]}
  - {kind: actuator_bias, values: [0.1]}
