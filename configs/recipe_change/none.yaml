# @package _global_
# train.yaml's small-budget recipe as it is (the row to compare the others against).
