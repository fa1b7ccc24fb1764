# exotherm training configuration for APG (exotherm.algos.apg): analytic policy gradients, the
# episode's reward backpropagated through the JAX reactor, the cost as a Lagrangian constraint.
#
# Not an OmniSafe algorithm: the sections are the RL configs' so that one config grammar,
# run folder and `exotherm evaluate` serve every learner. Keys APG reads are marked 'APG';
# the others are the on-policy keys every algo_cfgs/model_cfgs has, unused here.

algo: APG
seed: 0
train_cfgs:
  device: cpu
  vector_env_nums: 1
  # simulated env steps per seed: epochs = total_steps // steps_per_epoch  # APG
  total_steps: 480000
  seeds: [0, 1, 2]
algo_cfgs:
  # env steps per epoch: steps_per_epoch / horizon episodes simulated side by side  # APG
  steps_per_epoch: 4800
  # steps per window: one Adam step per window, the gradient stopped between windows  # APG
  truncation_length: 50
  # RK4 substeps per sample of the integrator the gradient is taken through  # APG
  grad_substeps: 8
  # standardise the policy input by the running statistics of the inputs seen  # APG
  obs_normalize: true
  # clip the gradient by global norm  # APG
  use_max_grad_norm: true
  max_grad_norm: 1.0
  # the policy's input ends with the jump detector's flag (exotherm.task.jump)  # APG
  observe_jump: true
  # unused by APG
  update_iters: 1
  batch_size: 64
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
  use_cost: true
logger_cfgs:
  use_tensorboard: false
  # checkpoint every save_model_freq epochs (and at the end)
  save_model_freq: 10
  log_dir: ./runs
  window_lens: 50
model_cfgs:
  weight_initialization_mode: kaiming_uniform  # APG
  actor_type: gaussian_learning
  # the actor's learning rate decays linearly to 0 over the epochs  # APG
  linear_lr_decay: false
  exploration_noise_anneal: false
  std_range: [0.5, 0.1]
  actor:
    hidden_sizes: [64, 64]  # APG
    activation: tanh  # APG
    lr: 0.001  # APG
  critic:  # unused by APG
    hidden_sizes: [32, 32]
    activation: tanh
    lr: 0.0003
lagrange_cfgs:
  # cost limit d on the episode cost E[C] (as PPOLag's)  # APG
  cost_limit: 80.0
  # initial value of the Lagrange multiplier  # APG
  lagrangian_multiplier_init: 0.001
  # learning rate of the Lagrange multiplier  # APG
  lambda_lr: 0.035
  # optimiser of the Lagrange multiplier  # APG
  lambda_optimizer: Adam
env_cfgs:
  # the protocol's eval mode (window 60-80, no early end), the clock observed
  task: {mode: eval, observe_time: true}
  model: {}
