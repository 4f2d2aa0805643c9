# multion plot <sweep>: a metric against env steps, one line per factor combination of the
# newest sweep of that name (mean +/- std over seeds), as a PNG also logged to the parent run.
#   multion plot aux_losses
#   multion plot agents metric=train/spl window=10 out=agents_spl.png
defaults:
  - plot_schema
  - tracking: mlflow
  - _self_

hydra:
  output_subdir: null
  run:
    dir: .
