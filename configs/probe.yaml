# multion probe: linear probes for observed / direction / distance on the GRU state of one or
# more checkpoints (the paper's Fig. 4): held-out accuracy and confusion matrices.
#   multion probe 'checkpoints=[runs/aux/latest.pt,runs/noaux/latest.pt]' num_episodes=100
defaults:
  - probe_schema
  - _self_

hydra:
  output_subdir: null
  run:
    dir: .
