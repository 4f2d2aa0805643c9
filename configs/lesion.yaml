# multion lesion: evaluate a grid's weights under lesions (map off, memoryless map, memory windows),
# one lesion record each, and the study's table.
#   multion lesion records=docs/results/table2_3on 'lesions=[intact,map_off,map_memoryless,memory_window:16]'
defaults:
  - lesion_schema
  - _self_

hydra:
  output_subdir: null
  run:
    dir: .
