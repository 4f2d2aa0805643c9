# @package _global_
# The training side of preset=learn_2on (configs/preset/learn_2on.yaml has its task, which eval shares):
# added by `multion train preset=learn_2on` only. The recipe itself is train.yaml's. 1.5M env steps:
# 46.8 +/- 4.6 % val Success over seeds 0 and 1 (50.0, 43.5; ablation=learn_2on_base, records in
# docs/results/learn_2on_base), 43 min per job with two jobs side by side (docs/multi_on.md).
total_steps: 1500000
ppo:
  num_steps: 128
  num_minibatches: 4
eval_episodes: 200
checkpoint_every: 20
