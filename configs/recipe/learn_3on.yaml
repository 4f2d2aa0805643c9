# @package _global_
# The training side of preset=learn_3on (configs/preset/learn_3on.yaml has its task, which eval shares):
# added by `multion train preset=learn_3on` only. The recipe itself is train.yaml's.
total_steps: 300000
ppo:
  num_steps: 128
  num_minibatches: 4
eval_episodes: 200
checkpoint_every: 20
