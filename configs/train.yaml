# multion train: PPO with auxiliary losses on the train split, then an evaluation on val.
# The defaults fit a laptop CPU (small houses, 1-ON, 64x64, a few minutes); preset=paper has
# the paper's sizes.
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

num_envs: 8
total_steps: 20000
scene:
  min_rooms: 2
  max_rooms: 4
  min_area: 30.0
  max_area: 60.0
dataset:
  num_goals: 1
  num_episodes: 200
  max_distance: 10.0
task:
  max_steps: 250
ppo:
  num_steps: 64
  num_minibatches: 2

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
