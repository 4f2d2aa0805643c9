# @package _global_
# ablation=learn_2on_base at 2M env steps instead of 1.5M (its curves still climbed at 1.5M):
# preset=learn_2on from scratch, NoMap + the three auxiliary losses, seeds 0 and 1, 200 VAL
# episodes with argmax. Run as learn_2on_base's jobs continued exactly from their 1.5M checkpoints
# (sweep_extend=true; constant lr and clip, so the same as 2M-step runs). Records (and fp16 weights)
# in docs/results/learn_2on_2m.
#   multion train -m ablation=learn_2on_2m hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/learn_2on_2m
sweep_name: learn_2on_2m
threads: 1
renderer:
  num_threads: 1
record_dir: docs/results/learn_2on_2m
record_weights: true
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_2on
      agent: no_map
      total_steps: 2000000
