settings:
  agents: 8
  algo: admm
  checkpoint_every: 10
  env: Hopper-v4
  iterations: 2000
  keep_checkpoints: 1
  name: agents=8_algo=admm_mean_output=tanh_seed=1
  seed: 1
  cg_iters: 10
  cg_tol: 1.0e-10
  cg_warm_start: false
  critic_epochs: 10
  critic_lr: 0.001
  critic_minibatch: 128
  critic_normalize_targets: true
  damping: 0.1
  gae_lambda: 0.95
  gamma: 0.99
  hidden:
  - 128
  - 128
  max_dense_d: 6000
  mean_output: tanh
  normalize_adv: true
  obs_clip: 10.0
  ppo_clip: 0.2
  ppo_epochs: 10
  ppo_lr: 0.0003
  ppo_minibatch: 64
  rho: 0.1
  steps: 1024
  delta: 0.01
  eta: 1.0
  fraction: 1.0
  ls_backtrack: 0.8
  ls_kl_factor: 1.5
  ls_steps: 10
  min_agents: 1
  obs_norm: true
  screen: 0.0
  step: linesearch
versions:
  python: 3.11.7
  cpu: AMD EPYC
  cpu_id: cpu family 26, model 2
  cpu_kernels: torch AVX512, openblas Haswell
  torch: 2.13.0+cpu
  gymnasium: 1.4.0
  mujoco: 4.0.1
  mujoco-core: 4.0.1
  numpy: 2.4.6
  mcap: 1.6.0
  ros-jazzy-rclpy: 7.1.6
  fednpg-ros: 0.1.0
launches:
- round: 0
  workers: 1
