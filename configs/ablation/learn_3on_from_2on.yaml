# @package _global_
# 3-ON as the second stage of a chain cut at its stage boundary: each seed's 2-ON weights from
# ablation=learn_2on_base (docs/results/learn_2on_base/s<seed>.weights.pt: 1.5M env steps of 2-ON
# from scratch) fine-tuned on preset=learn_3on (the same houses, three goals, a 400-step limit) for
# 1M env steps with a fresh optimizer and step count (init_from), seeds 0 and 1, each from its own
# seed's weights; NoMap + the three auxiliary losses, the main job's recipe. 200 VAL episodes,
# argmax. Records (and fp16 weights) in docs/results/learn_3on_from_2on.
#   multion train -m ablation=learn_3on_from_2on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/learn_3on_from_2on
sweep_name: learn_3on_from_2on
threads: 1
renderer:
  num_threads: 1
record_dir: docs/results/learn_3on_from_2on
record_weights: true
init_from: docs/results/learn_2on_base/s${seed}.weights.pt
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_3on
      agent: no_map
      total_steps: 1000000
