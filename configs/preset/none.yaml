# @package _global_
# No preset: train.yaml's / eval.yaml's own values (the default).
