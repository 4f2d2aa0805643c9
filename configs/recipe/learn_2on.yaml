# @package _global_
# The training side of preset=learn_2on (configs/preset/learn_2on.yaml has its task, which eval shares):
# added by `multion train preset=learn_2on` only. The recipe itself is train.yaml's. 2M env steps:
# 66.0 +/- 1.4 % val Success over seeds 0 and 1 (67.0, 65.0; ablation=learn_2on_2m, records in
# docs/results/learn_2on_2m), about 60 min of training per job with two jobs side by side; at 1.5M
# 46.8 +/- 4.6 (ablation=learn_2on_base; docs/multi_on.md).
total_steps: 2000000
ppo:
  num_steps: 128
  num_minibatches: 4
eval_episodes: 200
checkpoint_every: 20
