# multion render: write a PNG of RGB, depth and the top-down navigable map of one scene,
# and print the scene's statistics.
#   multion render split=val index=3 out=house.png
#   multion render scene=mesh scene.path=my_house.glb
defaults:
  - render_schema
  - scene: procedural
  - renderer: auto
  - _self_

renderer:
  width: 256
  height: 256

hydra:
  output_subdir: null
  run:
    dir: .
