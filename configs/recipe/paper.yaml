# @package _global_
# The reference's training recipe (Marza et al. 2022's code, habitat_baselines/config/multinav/
# ppo_multinav.yaml), applied by `multion train preset=paper` (train only: eval has no ppo).
num_envs: 16  # reference: NUM_PROCESSES 16 (ppo_multinav.yaml l. 12)
ppo:
  num_steps: 128  # reference: 128-step rollouts, 2 epochs x 4 minibatches (ppo_multinav.yaml)
  epochs: 2
  num_minibatches: 4
  decay_steps: 614400000  # reference: NUM_UPDATES 300000 x 16 envs x 128 steps (ppo_multinav.yaml l. 12, 15, 37)
  normalize_advantage: false  # reference: use_normalized_advantage: False (ppo_multinav.yaml l. 44)
  bootstrap_truncated: false  # reference: a time-limit cut is treated as terminal (ppo_trainer.py l. 241)
