# @package _global_
# A learning benchmark that fits a 2-core CPU in about 30 minutes: 1-ON in small houses
# (2-3 rooms, 30-50 m^2), goals 2-6 m away (geodesic), 150-step limit, 64x64 RGB-D,
# the reference PPO shape (16 envs x 128 steps, 2 epochs x 4 minibatches).
#   multion train preset=learn_1on agent=no_map seed=0
scene:
  min_rooms: 2
  max_rooms: 3
  min_area: 30.0
  max_area: 50.0
dataset:
  num_goals: 1
  num_episodes: 1000
  max_distance: 6.0
task:
  max_steps: 150
num_envs: 16
total_steps: 400000
ppo:
  num_steps: 128
  num_minibatches: 4
eval_episodes: 200
checkpoint_every: 20
