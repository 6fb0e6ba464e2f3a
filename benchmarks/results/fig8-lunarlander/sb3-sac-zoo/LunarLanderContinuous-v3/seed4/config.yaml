algo: sb3-sac
keep_checkpoints: 3
threads: 1
progress: false
tensorboard: false
preset: zoo
env_id: LunarLanderContinuous-v3
gym_id: LunarLander-v3
make_kwargs:
  continuous: true
seed: 4
device: cpu
target_return: 200.0
eval_every: 10000
eval_episodes: 100
checkpoint_every: 10000
total_steps: 200000
sb3-sac:
  sb3_class: stable_baselines3.SAC
  preset: zoo
  hyperparameters:
    n_timesteps: 500000
    policy: MlpPolicy
    batch_size: 256
    learning_rate: lin_7.3e-4
    buffer_size: 1000000
    ent_coef: auto
    gamma: 0.99
    tau: 0.01
    train_freq: 1
    gradient_steps: 1
    learning_starts: 10000
    policy_kwargs:
      net_arch:
      - 400
      - 300
  schedule_timesteps: 500000
  given: {}
  versions:
    stable-baselines3: 2.9.2
    sb3-contrib: 2.9.2
    rl_zoo3: 2.9.2
    torch: 2.13.0+cpu
    gymnasium: 1.4.0
  zoo:
    file: rl_zoo3/hyperparams/sac.yml
    key: LunarLanderContinuous-v3
