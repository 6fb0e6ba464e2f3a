algo: sb3-td3
keep_checkpoints: 3
threads: 1
progress: false
tensorboard: false
preset: zoo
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
sb3-td3:
  sb3_class: stable_baselines3.TD3
  preset: zoo
  hyperparameters:
    n_timesteps: 300000
    policy: MlpPolicy
    gamma: 0.98
    buffer_size: 200000
    learning_starts: 10000
    noise_type: normal
    noise_std: 0.1
    gradient_steps: 1
    train_freq: 1
    learning_rate: 0.001
    policy_kwargs:
      net_arch:
      - 400
      - 300
  schedule_timesteps: 300000
  given: {}
  versions:
    stable-baselines3: 2.9.2
    sb3-contrib: 2.9.2
    rl_zoo3: 2.9.2
    torch: 2.13.0+cpu
    gymnasium: 1.4.0
  zoo:
    file: rl_zoo3/hyperparams/td3.yml
    key: LunarLanderContinuous-v3
