# The shipped agent's recipe, one command from nothing: python -m train --config train/configs/recipe.yaml
# 1. imitation (train.imitation): the planner plays 300 matches of the fast variant; the slot network
#    (policies.slot_policy) is cloned on its decisions; three DAgger rounds follow (the student plays, the
#    planner takes over half its decisions and labels all of them), cloning again on all data each time;
# 2. PPO (MaskablePPO) fine-tunes the student against the greedy opponent, with a small step size;
# 3. the final evaluation on the full stack. Run it for --seed 1 and --seed 2 (out_dir from --out-dir).
env_id: EurobotMissionFast-v0
eval_env_id: EurobotMissionFast-v0
total_timesteps: 20000
n_envs: 2
seed: 1
eval_freq: 4000
eval_episodes: 10
eval_seed: 50000
checkpoint_freq: 4000
final_eval_env_id: EurobotMission-v0
final_eval_episodes: 20
out_dir: runs/recipe
imitation:
  teacher: planner
  rounds: 4
  matches: 300
  beta: 0.5
  epochs: 15
  learning_rate: 0.001
  batch_size: 256
  value_coef: 0.5
  workers: 2
ppo:
  policy: slot
  hidden: 64
  learning_rate: 0.00005
  n_steps: 512
  batch_size: 256
  n_epochs: 4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.1
  ent_coef: 0.0
