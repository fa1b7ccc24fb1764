# exotherm training configuration for CPO.
#
# Key names and sections are OmniSafe 0.5.0's (without its `defaults:` wrapper).
# Values marked 'Table 3' (and cost_limit, total_steps, seeds) are the paper's training
# protocol (Section 2.6.5, Table 3); every other value is OmniSafe 0.5.0's default for
# CPO, read from omnisafe/configs/on-policy/CPO.yaml at tag v0.5.0
# (commit acf201a3022b66e27d1ed6b9c3657190b84a1768, PKU-Alignment/omnisafe).
# Left out of OmniSafe's file: train_cfgs.torch_threads and train_cfgs.parallel (torch/MPI),
# logger_cfgs.use_wandb and wandb_project (no wandb). Added by exotherm: train_cfgs.seeds and
# env_cfgs. Validated on load by exotherm.runconfig.load_config.

algo: CPO
# seed of a single run (a run folder's resolved config holds its own seed)
seed: 0
train_cfgs:
  # device for JAX: cpu, gpu or auto (OmniSafe's default: cpu)
  device: cpu
  # number of environments stepped side by side per seed
  vector_env_nums: 1
  # total number of environment steps to train, per seed (paper: 6e6)
  total_steps: 6000000
  # seeds of the protocol, trained as one vmapped batch (paper: 9 seeds)
  seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8]
algo_cfgs:
  # environment steps collected per epoch (per seed)
  steps_per_epoch: 5000  # Table 3
  # passes over the epoch's data (for PCPO/CPO: critic passes; the actor takes one trust-region step)
  update_iters: 10
  # minibatch size (critic updates)
  batch_size: 128  # Table 3
  # target KL divergence (trust-region radius delta)
  target_kl: 0.01
  # entropy bonus coefficient (unused by the trust-region step)
  entropy_coef: 0.0
  # normalise rewards (paper: on; OmniSafe's default: off)
  reward_normalize: true  # Section 2.6.5
  # normalise costs (paper: on; OmniSafe's default: off)
  cost_normalize: true  # Section 2.6.5
  # normalise observations
  obs_normalize: true  # Section 2.6.5
  # stop the update passes once the KL divergence exceeds target_kl
  kl_early_stop: false
  # clip gradients by global norm
  use_max_grad_norm: true
  max_grad_norm: 40.0
  # L2 penalty on the critics' parameters
  use_critic_norm: true
  critic_norm_coef: 0.001
  # discount factors of reward and cost
  gamma: 0.995  # Table 3
  cost_gamma: 0.995  # Table 3
  # GAE lambda of reward and cost
  lam: 0.97  # Table 3
  lam_c: 0.97  # Table 3
  # advantage estimator (exotherm implements gae)
  adv_estimation_method: gae
  # standardise the reward advantage (mean 0, std 1); centre the cost advantage (mean 0)
  standardized_rew_adv: true
  standardized_cost_adv: true
  # reward -= penalty_coef * cost in the buffer
  penalty_coef: 0.0
  # learn a cost critic and cost advantages
  use_cost: true
  # damping added to the Fisher-vector product: (F + cg_damping I) x
  cg_damping: 0.1
  # conjugate-gradient iterations
  cg_iters: 15
  # in OmniSafe's file, unused by its code
  fvp_obs: null
  # cost limit d (paper: 80)
  cost_limit: 80.0
  # Fisher-vector products use every fvp_sample_freq-th observation
  fvp_sample_freq: 1
logger_cfgs:
  # write TensorBoard event files
  use_tensorboard: true
  # checkpoint every save_model_freq epochs (and at the end)
  save_model_freq: 100
  # root of the run folders
  log_dir: ./runs
  # episodes in the EpRet/EpCost/EpLen window. OmniSafe's YAML says 100, but 0.5.0's
  # PolicyGradient registers Metrics/EpRet, EpCost and EpLen with window_length=50 (hard-coded,
  # window_lens is not read), so 50 is the value OmniSafe actually used
  window_lens: 50
model_cfgs:
  weight_initialization_mode: kaiming_uniform
  # Gaussian actor with a learned, state-independent log-std
  actor_type: gaussian_learning
  # the actor's learning rate decays linearly to 0 over the epochs (no actor optimiser here)
  linear_lr_decay: true
  # anneal the std over std_range instead of learning it
  exploration_noise_anneal: false
  std_range: [0.5, 0.1]
  actor:
    hidden_sizes: [32, 32]  # Table 3
    activation: tanh  # Table 3
    # none: the actor is moved by the trust-region step, not by an optimiser
    lr: null
  critic:
    hidden_sizes: [32, 32]  # Table 3
    activation: tanh  # Table 3
    lr: 0.001
env_cfgs:
  # overrides of exotherm.task.config.TaskConfig fields (e.g. horizon, cost_weight)
  task: {}
  # overrides of exotherm.model.params.CSTRParams fields
  model: {}
