# multion report: an evaluation as one self-contained HTML page (summary, per-leg success, how
# episodes ended, a sortable / filterable episode table; with a checkpoint, each episode's path on
# the house's map and the frames of a few episodes of each outcome, with the map the agent read and
# its auxiliary heads against their labels). The eval keys (dataset.*,
# num_envs, seed, ...) apply when it plays a checkpoint without an eval file.
#   multion report eval=eval.json checkpoint=checkpoints/<run>/latest.pt out=report.html
#   multion report checkpoint=<ckpt> dataset.num_episodes=200 'episodes=[val_3]'
#   multion report 'evals=[intact.json,map_off.json]' 'checkpoints=[<ckpt>,<ckpt>]'
#   multion report eval=follower.json frames_in_all=20     # a non-learned agent's file replays alone
defaults:
  - report_schema
  - scene: procedural
  - simulator: batched
  - renderer: auto
  - sensors: [rgb, depth, target_class, previous_action]
  - metrics: [success, progress, spl, ppl, distance_to_goal, episode_length, collisions]
  - agent: follower
  - _self_
  - preset: none

hydra:
  output_subdir: null
  run:
    dir: .
