# multion compare: paired comparisons of evaluations on the same episodes (differences with 95 % CIs,
# discordant counts, exact McNemar p, per metric and per leg).
#   multion compare 'evals=[intact.json,map_off.json]' out=compare.md
defaults:
  - compare_schema
  - _self_

hydra:
  output_subdir: null
  run:
    dir: .
