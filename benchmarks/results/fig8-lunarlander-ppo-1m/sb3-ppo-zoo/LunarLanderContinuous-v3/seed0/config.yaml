algo: sb3-ppo
keep_checkpoints: 3
threads: 1
progress: false
tensorboard: false
preset: zoo
env_id: LunarLanderContinuous-v3
gym_id: LunarLander-v3
make_kwargs:
  continuous: true
seed: 0
device: cpu
target_return: 200.0
eval_every: 10000
eval_episodes: 100
checkpoint_every: 10000
total_steps: 1000000
sb3-ppo:
  sb3_class: stable_baselines3.PPO
  preset: zoo
  hyperparameters:
    n_envs: 16
    n_timesteps: 1000000
    policy: MlpPolicy
    n_steps: 1024
    batch_size: 64
    gae_lambda: 0.98
    gamma: 0.999
    n_epochs: 4
    ent_coef: 0.01
  schedule_timesteps: 1000000
  given: {}
  versions:
    stable-baselines3: 2.9.2
    sb3-contrib: 2.9.2
    rl_zoo3: 2.9.2
    torch: 2.13.0+cpu
    gymnasium: 1.4.0
  zoo:
    file: rl_zoo3/hyperparams/ppo.yml
    key: LunarLanderContinuous-v3
