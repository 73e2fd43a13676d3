# The shipped agent's recipe, one command from nothing: python -m train --config train/configs/recipe.yaml
# (--seed N --out-dir DIR for another training seed).
# 1. imitation (train.imitation): the planner, searching wider than the planner policy's defaults
#    (teacher_config: a beam of 96 plans and at most 100,000 generated, against 24 and 12,000; it scores
#    about 5 points more on the fast variant), plays 300 matches of the fast variant against the greedy
#    opponent; the slot network (policies.slot_policy) is cloned on its decisions; three DAgger rounds
#    follow (the student plays, the planner takes over half its decisions and labels all of them), and the
#    student is cloned again on all rounds' data each time; each round's student is evaluated (the curve);
# 2. no PPO after it (total_timesteps 0): fine-tuning the student with the PPO settings below lowered the
#    fast variant's periodic evaluation from 94.7 to 92.3 and 90.8 (4,000 and 8,000 decisions, seed 1); set
#    total_timesteps to try it again;
# 3. the final evaluation on the full stack (20 held-out seeds).
env_id: EurobotMissionFast-v0
eval_env_id: EurobotMissionFast-v0
total_timesteps: 0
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
  teacher_config: {beam_width: 96, max_generated: 100000}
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
