# multion train: PPO with auxiliary losses on the train split, then an evaluation on val.
# The defaults fit a laptop CPU (small houses, 1-ON, 64x64, minutes: see below); preset=paper
# has the paper's sizes and recipe.
#   multion train agent=no_map 'loss/aux=[direction,distance,observed]' total_steps=50000
#   multion train resume=checkpoints/<run>/latest.pt
defaults:
  - train_schema
  - scene: procedural
  - simulator: batched
  - renderer: auto
  - sensors: [rgb, depth, target_class, previous_action, gps, compass, oracle_map, oracle_ego_map, observed_label, direction_label, distance_label]
  - metrics: [success, progress, spl, ppl, distance_to_goal, episode_length, collisions]
  - agent: no_map
  - loss/rl: ppo
  - loss/aux: [direction, distance, observed]
  - tracking: mlflow
  - _self_
  # after _self_: a preset overrides this file's values (command-line overrides still win)
  - preset: none
  # the training recipe of that preset, if it has one (configs/recipe/<preset>.yaml; train only)
  - optional recipe: ${preset}
  # a named sweep (multion train -m ablation=aux_losses): sets hydra.sweeper.params
  - ablation: null

# The main job (`multion train` with no arguments): NoMap with the three auxiliary losses on
# small generated houses (2-3 rooms, 30-50 m^2), 1-ON with goals 2-6 m away, a 150-step limit,
# 64x64 RGB-D, 16 envs x 128 steps; the small-budget recipe found by ablation=recipe_1on and
# recipe_1on_b (docs/results.md): a constant lr and clip, max grad norm 0.5, the auxiliary
# gradients clipped apart from PPO's (their factors measured once per update), 400k env steps
# (README, Quick start).
# Then 100 val episodes, argmax, next to the random agent.
num_envs: 16
total_steps: 400000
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
ppo:
  num_steps: 128
  num_minibatches: 4
  linear_decay: false
  max_grad_norm: 0.5
loss:
  aux_grad_mode: separate
  aux_clip_every: 8  # the two clip factors measured once per update (of 2 x 4 minibatches)
eval_episodes: 100

hydra:
  output_subdir: null
  run:
    dir: .
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  callbacks:
    sweep:
      _target_: multion.experiments.sweep.SweepCallback
