# @package _global_
# Does the learning recipe learn 2-ON and 3-ON (README "Results")? NoMap with the three auxiliary
# losses (the learning preset's agent) on preset=learn_2on and preset=learn_3on (the main job's
# houses, 2 or 3 goals, 300- and 400-step limits), 600k env steps (twice the presets' 300k, at
# which 2-ON had learned only its first goal), seeds 0 and 1, one thread per job, two jobs at a
# time; each job ends with 200 VAL episodes (argmax) next to the random agent on the same
# episodes (the test split stays the reproduction's). The seed varies slowest: the first two
# jobs are seed 0 of both presets.
#   multion train -m ablation=learn_kon hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table learn_kon
#   multion plot learn_kon metric=train/progress window=5
sweep_name: learn_kon
threads: 1
renderer:
  num_threads: 1
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_2on,learn_3on
      agent: no_map
      total_steps: 600000
