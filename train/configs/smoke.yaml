# A few hundred decisions: checks that training runs end to end (tests use this shape).
env_id: EurobotMissionFast-v0
eval_env_id: EurobotMissionFast-v0
total_timesteps: 256
n_envs: 1
seed: 0
eval_freq: 128
eval_episodes: 1
checkpoint_freq: 128
final_eval_env_id: EurobotMissionFast-v0
final_eval_episodes: 1
out_dir: runs/smoke
ppo:
  n_steps: 64
  batch_size: 32
  n_epochs: 2
