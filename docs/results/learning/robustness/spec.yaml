# Issue 20: the learned controllers (APG, DAgger, and PPO with the clock and the jump flag; 3 seeds each) beside
# the PI, the NMPC and the DP on perturbed plants,
# alone and behind the window-aware shield, with DP-plant (the DP solved for each point's plant) as the
# reference of the gap column and the judge of the avoidable steps above T_hard.
#
#   exotherm robustness docs/results/learning/robustness/spec.yaml --runs runs/learning-report/study \
#       --out runs/learning-report/robustness
episodes: 30
eval_seed: 1234
horizon: 300
controllers:
  runs: true            # APG, DAgger and PPO under --runs
  pi: true
  nmpc: true            # the NMPC (Python), on all 30 episodes of each point
  shield: [APG, DAgger, PPO, PI]
  safe_set: windowed
  dp: true
  dp_grid: {n_ca: 31, dT: 1.0, n_actions: 21}   # the coarse grid the DAgger expert was solved on
perturbations:
  - {kind: UA, values: [-30]}
  - {kind: actuator_lag, values: [0.2]}
  - {kind: noise_scale, values: [2]}
