# @package _global_
# The training side of preset=learn_3on (configs/preset/learn_3on.yaml has its task, which eval shares):
# added by `multion train preset=learn_3on` only. The recipe itself is train.yaml's. A chain of two
# stages in the same houses: 2-ON from scratch for 1.5M env steps (preset=learn_2on's task and
# budget), then 3-ON from its final weights for 1M. Measured as the two jobs of that chain cut at
# its stage boundary (ablation=learn_2on_base, then ablation=learn_3on_from_2on from each seed's
# 2-ON weights): 55.8 +/- 12.4 % val Success over seeds 0 and 1 (docs/multi_on.md).
total_steps: 2500000  # the stages' steps together (each stage runs its own)
stages:
  - {name: 2on, total_steps: 1500000, dataset: {num_goals: 2}, task: {max_steps: 300}}
  - {name: 3on, total_steps: 1000000}
ppo:
  num_steps: 128
  num_minibatches: 4
eval_episodes: 200
checkpoint_every: 20
