# @package _global_
# The training side of preset=learn_1on (configs/preset/learn_1on.yaml has its task, which eval shares):
# added by `multion train preset=learn_1on` only. The recipe itself is train.yaml's.
total_steps: 400000
ppo:
  num_steps: 128
  num_minibatches: 4
eval_episodes: 200
checkpoint_every: 20
