# The disturbance window against the safety layers' clock, the window guarded with a 20-step margin (issue 19); results: docs/results/robustness/window/.
#
#   exotherm robustness docs/results/robustness/window-spec-margin.yaml --out runs/robustness-window-margin
#
# The filter and the shield guard the DP's window-aware set S_t of the NOMINAL eval task (the +20 K
# jump at a step in 60-80); at each point here the plant's jump comes in another window, which
# neither layer is told. DP-plant is the DP solved for that plant (jump window known, true state):
# the reference of the gap column, and its per-scenario verdict gives every row's avoidable steps
# above T_hard (steps above T_hard in scenarios some controller could have kept below it).
# Cost (estimates): PI and PI+shield are JAX (seconds per point); DP-plant one solve per point
# (~30 CPU-s on the default grid) and DP-nominal one; PI+filter runs in Python (~20 ms per step:
# 20 episodes x 300 steps ~ 2 min per point). No trained runs: give --out.
episodes: 100           # per point and controller, on the common scenarios of the point
eval_seed: 1234
horizon: 300
controllers:
  runs: false           # no trained runs: the PI and the DP, behind the two layers
  pi: true              # PI (and PI+shield, PI+filter: the inner controller)
  shield: [PI]          # PI behind the JAX shield of the nominal task's S_t
  filter: [PI]          # PI behind the predictive safety filter, the same set
  safe_set: windowed    # the DP's window-aware S_t (the clock); robust: the time-blind set
  window_margin: 20     # ... of the nominal window widened by 20 steps on each side: 40-100
  python_episodes: 20   # PI+filter: the first 20 of the same 100 scenarios (Python: ms per step)
  dp: true              # DP-plant (the DP of each point's plant, and its verdict) and DP-nominal
perturbations:
  - {kind: disturbance_window, values: [[20, 40], [40, 60], [80, 100], [100, 120]]}  # steps (nominal 60-80)
