algo: sb3-sac
keep_checkpoints: 3
threads: 1
progress: false
tensorboard: false
preset: table-iv-a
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
sb3-sac:
  sb3_class: stable_baselines3.SAC
  preset: table-iv-a
  hyperparameters:
    buffer_size: 1048576
    batch_size: 128
    learning_rate: 0.0001
    learning_starts: 1024
    train_freq: 1024
    gradient_steps: 1024
    ent_coef: auto
    target_entropy: log-dim
    policy_kwargs:
      net_arch:
      - 256
      - 256
      - 256
      activation_fn: nn.ReLU
  schedule_timesteps: null
  given: {}
  versions:
    stable-baselines3: 2.9.2
    sb3-contrib: 2.9.2
    rl_zoo3: 2.9.2
    torch: 2.13.0+cpu
    gymnasium: 1.4.0
