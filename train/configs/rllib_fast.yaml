# RLlib PPO with action masking on the fast variant: two env runners of one env each,
# the same PPO hyperparameters as fast.yaml. python -m train --config train/configs/rllib_fast.yaml
# (the backend is set here; --address auto to run on a started Ray cluster).
backend: rllib
env_id: EurobotMissionFast-v0
eval_env_id: EurobotMissionFast-v0
total_timesteps: 75000
seed: 1
eval_freq: 10000
eval_episodes: 8
eval_seed: 50000
checkpoint_freq: 5000
final_eval_env_id: EurobotMission-v0
final_eval_episodes: 20
out_dir: runs/rllib_fast
rllib:
  num_env_runners: 2
  num_envs_per_env_runner: 1
ppo:
  learning_rate: 0.0003
  n_steps: 512
  batch_size: 256
  n_epochs: 8
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.01
  net_arch: [256, 256]
