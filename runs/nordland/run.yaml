# The rerun of configs/nordland.yaml that replaces the published docs/results/nordland (issue 33: its saved
# results were lost with the checkout that made them, so it cannot be republished without training again).
# As that run: three seeds of the 4096-d c1 CAE, 40 epochs, fp32 throughout (so that the pieces compute alike
# on every CPU they resume on). Finished in session 25 and published by `caevpr publish .runs/nordland nordland`.
config: configs/nordland.yaml
set:
  train.seeds: [43, 44, 45]
  features.fast: false
  train.fast: false
