# The full run of configs/real.yaml (issue 33): the paper's AlexNet and CAEs on real Nordland, tested on
# Nordland and Gardens Point. fp32 throughout, so that the pieces run on different CPUs compute alike
# (bf16 autocast only where a CPU has bf16 hardware would change the numerics from piece to piece).
# Resumed with `caevpr longrun start runs/real` (see README.md here).
config: configs/real.yaml
set:
  features.fast: false
  train.fast: false
