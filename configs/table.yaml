# multion table <sweep>: Success / Progress / SPL / PPL (mean +/- std over seeds, and the number
# of seeds) per factor combination of the newest sweep of that name, from mlflow.
#   multion table aux_losses
#   multion table agents_paper paper=true format=latex out_dir=results/
#   multion table mini tracking.uri=/path/to/mlruns sweep_id=20261214-101500-ab12cd
defaults:
  - table_schema
  - tracking: mlflow
  - _self_

hydra:
  output_subdir: null
  run:
    dir: .
