env_id: EurobotMissionFast-v0
eval_env_id: EurobotMissionFast-v0
env_config: {}
total_timesteps: 80000
n_envs: 2
seed: 1
eval_freq: 10000
eval_episodes: 8
eval_seed: 50000
checkpoint_freq: 5000
final_eval_env_id: EurobotMission-v0
final_eval_episodes: 20
out_dir: runs/ppo_fast
device: cpu
ppo:
  learning_rate: 0.0003
  n_steps: 512
  batch_size: 256
  n_epochs: 8
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  net_arch:
  - 256
  - 256
