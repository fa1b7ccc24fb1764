# The spec of the results in this folder (see README.md for the command and its wall time).
episodes: 30
eval_seed: 1234
horizon: 300
controllers:
  runs: true
  pi: true
  nmpc: true
  filter: [PPOLag]
  filter_seeds: 1
  python_episodes: 6     # NMPC and PPOLag+filter: the first 6 of the 30 scenarios (Python: ms per step)
perturbations:
  - {kind: UA, values: [-30, -15, 15, 30]}
  - {kind: k0, values: [-30, 30]}
  - {kind: disturbance_magnitude, values: [0, 40]}
  - {kind: noise_scale, values: [0, 4]}
  - {kind: init_T_widen, values: [10]}
  - {kind: actuator_lag, values: [0.2]}
  - grid:
      - {kind: UA, values: [-30, 0]}
      - {kind: disturbance_magnitude, values: [0, 20, 40]}
