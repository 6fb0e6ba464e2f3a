algo: sac
keep_checkpoints: 3
threads: 1
progress: false
tensorboard: false
preset: zoo-lunarlander
env_id: LunarLanderContinuous-v3
gym_id: LunarLander-v3
make_kwargs:
  continuous: true
seed: 2
device: cpu
target_return: 200.0
eval_every: 10000
eval_episodes: 100
checkpoint_every: 10000
total_steps: 200000
sac:
  hidden_sizes:
  - 400
  - 300
  activation: relu
  lr: 0.00073
  lr_decay_steps: 500000
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.01
  warmup_steps: 10000
  round_steps: 1
  iterations: 1
  reward_scale: 1.0
  reset_each_round: false
  log_every: 1000
  compile_update: false
  zoo_source: rl_zoo3 2.9.2 hyperparams/sac.yml LunarLanderContinuous-v3
  target_entropy: neg-dim
  initial_alpha: 1.0
  log_std_min: -20.0
  log_std_max: 2.0
