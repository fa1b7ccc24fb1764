# exotherm sweep docs/examples/sweep_cost_limits.yaml --out runs/cost-limits
#
# The paper's five algorithms (plus the PID Lagrangian) under three cost limits and two
# termination penalties, 9 seeds in units of 3 (vmapped), each unit evaluated on the
# protocol's 100 episodes. PPO has no cost limit: it runs once per termination penalty.
# Units: 2 (PPO) + 5 algorithms x 3 cost limits x 2 penalties = 32 configs x 3 seed chunks = 96.
name: cost-limits
algorithms: [PPO, PPOLag, PCPO, FOCOPS, P3O, CPPOPID]
seeds: 0-8
seeds_per_unit: 3
total_steps: 6e6
grid:
  cost_limit: [40, 80, 120]
env:
  termination_penalty: [0, 100]
evaluate: {episodes: 100, eval_seed: 1234, horizon: 300}
num_cpus: 1
max_retries: 3
