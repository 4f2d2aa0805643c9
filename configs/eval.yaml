# multion eval: an agent over N episodes of a split -> Success / Progress / SPL / PPL table and
# per-episode JSON.
#   multion eval agent=follower dataset.split=val dataset.num_episodes=100
#   multion eval agent=random preset=paper
defaults:
  - eval_schema
  - scene: procedural
  - simulator: batched
  - renderer: auto
  - sensors: [rgb, depth, target_class, previous_action]
  - metrics: [success, progress, spl, ppl, distance_to_goal, episode_length, collisions]
  - agent: follower
  - _self_
  # after _self_: a preset overrides this file's values (command-line overrides still win)
  - preset: none

hydra:
  output_subdir: null
  run:
    dir: .
