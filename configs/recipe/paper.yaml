# @package _global_
# The reference's training recipe (Marza et al. 2022's code, habitat_baselines/config/multinav/
# ppo_multinav.yaml), applied by `multion train preset=paper` (train only: eval has no ppo).
eval_episodes: 1000  # the paper evaluates 1,000 episodes
num_envs: 16  # reference: NUM_PROCESSES 16 (ppo_multinav.yaml l. 12)
ppo:
  linear_decay: true  # reference: linear decay of lr and clip (ppo_multinav.yaml l. 41-42)
  max_grad_norm: 0.2  # reference: max_grad_norm 0.2 (ppo_multinav.yaml)
  num_steps: 128  # reference: 128-step rollouts, 2 epochs x 4 minibatches (ppo_multinav.yaml)
  epochs: 2
  num_minibatches: 4
  decay_steps: 614400000  # reference: NUM_UPDATES 300000 x 16 envs x 128 steps (ppo_multinav.yaml l. 12, 15, 37)
  normalize_advantage: false  # reference: use_normalized_advantage: False (ppo_multinav.yaml l. 44)
  bootstrap_truncated: false  # reference: a time-limit cut is treated as terminal (ppo_trainer.py l. 241)
loss:
  aux_grad_mode: joint  # reference: one clip of the summed PPO + auxiliary gradient
