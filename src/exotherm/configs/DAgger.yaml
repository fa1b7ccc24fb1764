# exotherm training configuration for DAgger (exotherm.algos.dagger): imitation of the DP's
# reward-optimal policy of an `exotherm oracle` folder on the states the learner visits.
#
# Not an OmniSafe algorithm: the sections are the RL configs' so that one config grammar,
# run folder and `exotherm evaluate` serve every learner. Keys DAgger reads are marked
# 'DAgger'; the others are the on-policy keys every algo_cfgs/model_cfgs has, unused here.
# Give the expert with --set algo_cfgs.oracle=DIR (an oracle folder of the same task and model).

algo: DAgger
seed: 0
train_cfgs:
  device: cpu
  vector_env_nums: 1
  # simulated env steps per seed: rounds = total_steps // steps_per_epoch  # DAgger
  total_steps: 60000
  seeds: [0, 1, 2]
algo_cfgs:
  # env steps per round (whole episodes: a multiple of the horizon)  # DAgger
  steps_per_epoch: 3000
  # Adam steps per round = update_iters * ceil(steps_per_epoch / batch_size)  # DAgger
  update_iters: 200
  # regression minibatch, drawn from the whole aggregate  # DAgger
  batch_size: 256
  # standardise the policy input by the aggregate's mean and std  # DAgger
  obs_normalize: true
  # clip the regression gradient by global norm  # DAgger
  use_max_grad_norm: true
  max_grad_norm: 10.0
  # the expert's oracle folder (required)  # DAgger
  oracle: null
  # rounds in which the expert, not the learner, drives the rollouts (DAgger's beta_1 = 1)  # DAgger
  expert_rounds: 1
  # the policy's input ends with the jump detector's flag (exotherm.task.jump)  # DAgger
  observe_jump: true
  # unused by DAgger
  target_kl: 0.02
  entropy_coef: 0.0
  reward_normalize: false
  cost_normalize: false
  kl_early_stop: false
  use_critic_norm: false
  critic_norm_coef: 0.0
  gamma: 0.995
  cost_gamma: 0.995
  lam: 0.97
  lam_c: 0.97
  adv_estimation_method: gae
  standardized_rew_adv: false
  standardized_cost_adv: false
  penalty_coef: 0.0
  use_cost: false
logger_cfgs:
  use_tensorboard: false
  # checkpoint every save_model_freq rounds (and at the end)
  save_model_freq: 1
  log_dir: ./runs
  window_lens: 50
model_cfgs:
  weight_initialization_mode: kaiming_uniform  # DAgger
  actor_type: gaussian_learning
  # the regression's learning rate decays linearly to 0 over the rounds  # DAgger
  linear_lr_decay: false
  exploration_noise_anneal: false
  std_range: [0.5, 0.1]
  actor:
    hidden_sizes: [64, 64]  # DAgger
    activation: tanh  # DAgger
    lr: 0.001  # DAgger
  critic:  # unused by DAgger
    hidden_sizes: [32, 32]
    activation: tanh
    lr: 0.0003
env_cfgs:
  # the expert's task: the protocol's eval mode (window 60-80, no early end), the clock observed
  task: {mode: eval, observe_time: true}
  model: {}
