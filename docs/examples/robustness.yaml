# exotherm robustness docs/examples/robustness.yaml --runs runs/study-paper
#
# Every trained run below --runs, the PI baseline, the NMPC and PPOLag behind the predictive
# safety filter, all built for the NOMINAL plant, on perturbed plants (evaluation only).
# One-at-a-time sweeps (each a line of values; the nominal value is added to every line) and
# one two-axis grid (a heat map). Output: <runs>/robustness/ (table, figures, Parquet per point).
# Cost: JAX controllers ~1 s per point after one compilation; NMPC and the filter run in Python
# (~2-5 ms per step: 30 episodes x 300 steps ~ 20-45 s per point each).
episodes: 30            # per point and controller, on the common scenarios of the point
eval_seed: 1234
horizon: 300
controllers:
  runs: true            # the trained runs (seeds of an algorithm stacked, as exotherm evaluate does)
  pi: true              # the PI baseline (tuned on the nominal model)
  nmpc: true            # NMPC on the noisy measurement, nominal model
  filter: [PPOLag]      # algorithms also evaluated behind the safety filter (nominal model)
  filter_seeds: 1       # seeds per filtered algorithm (the first ones)
  python_episodes: 30   # episodes of the Python rows: NMPC, filtered (the first ones of the same scenarios)
  # shield: [PPOLag, PI] # also behind the JAX shield (rows <name>+shield; JAX: every seed, all episodes)
  # safe_set: windowed   # the DP's set of the filter and the shield: windowed (S_t, the nominal window) or robust
perturbations:
  - {kind: UA, values: [-30, -20, -10, 10, 20, 30]}        # % of the nominal UA (less UA: less cooling)
  - {kind: k0, values: [-30, -10, 10, 30]}                 # % of the pre-exponential factor
  - {kind: delta_H, values: [-20, 20]}                     # % of the heat of reaction
  - {kind: E_over_R, values: [-2, 2]}                      # % (E/R sits in an exponent: 2 % is a lot)
  - {kind: C_Af, values: [-20, 20]}                        # % of the feed concentration
  - {kind: T_f, values: [-2, 2]}                           # % of the feed temperature (2 % = 7 K)
  - {kind: disturbance_magnitude, values: [0, 10, 30, 40]} # K (nominal 20)
  - {kind: disturbance_window, values: [[20, 40], [120, 140], [200, 220]]}  # steps (nominal 60-80)
  - {kind: noise_scale, values: [0, 2, 4]}                 # x the nominal sigma (C_A and T)
  - {kind: init_T_widen, values: [5, 10]}                  # K on both sides of T(0) ~ U[345, 365]
  - {kind: init_CA_widen, values: [0.1, 0.2]}              # mol/L on both sides of C_A(0) ~ U[0.6, 1.0]
  - {kind: actuator_bias, values: [-0.1, 0.1]}             # action units (0.1 = 7 K of T_c)
  - {kind: actuator_lag, values: [0.05, 0.2, 0.5]}         # time constant [min] of a lag on T_c (dt = 0.05)
  - grid:
      - {kind: UA, values: [-30, -15, 0]}
      - {kind: disturbance_magnitude, values: [0, 20, 40]}
