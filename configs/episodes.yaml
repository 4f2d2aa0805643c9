# multion episodes: generate k-ON episodes on the scenes of a split and write a MultiON json.gz
# file (the challenge's format), then evaluate or train on it with dataset.path=<file>.
#   multion episodes dataset.split=val dataset.num_episodes=100 dataset.num_goals=3 out=val_3on.json.gz
#   multion eval agent=follower dataset.path=val_3on.json.gz dataset.split=val
defaults:
  - episodes_schema
  - scene: procedural
  - _self_

hydra:
  output_subdir: null
  run:
    dir: .
