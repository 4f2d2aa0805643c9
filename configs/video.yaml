# multion video: one episode played by a checkpoint, as a GIF / MP4 and a PNG strip of steps:
# RGB, depth, the top-down map with the trajectory and goals, and the oracle egocentric map with
# the target (green ring) and where the direction + distance heads place it (red cross).
#   multion video checkpoint=checkpoints/<run>/latest.pt episode=3
#   multion video checkpoint=<ckpt> episode=0 out=ep0.mp4 strip_steps=[0,10,20,30]
defaults:
  - video_schema
  - _self_

hydra:
  output_subdir: null
  run:
    dir: .
