# @package _global_
# The training side of preset=learn_1on (configs/preset/learn_1on.yaml has its task, which eval shares):
# added by `multion train preset=learn_1on` only. The recipe itself is train.yaml's.
total_steps: 640000  # 74.0 +/- 1.4 % val Success in 23 min for two seeds side by side (docs/results.md)
ppo:
  num_steps: 128
  num_minibatches: 4
eval_episodes: 200
checkpoint_every: 20
