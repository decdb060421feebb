# made by `python -m caevpr.longrun start runs/nordland` from configs/nordland.yaml; do not edit here
data:
  kind: nordland
  root: ../shared/data/nordland_trimmed
  environment: train journey
  skip_unreadable: false
  traversals:
  - name: summer
    condition: summer
  - name: winter
    condition: winter
demo:
  seed: 7
  blocks: 7
  block_m: 80.0
  street_m: 14.0
  route_m: 2000.0
  frame_m: 6.0
  width: 640
  height: 480
  gps_noise_m: 1.5
  traversals:
  - name: sun_cloud
    condition: sun_cloud
  - name: night
    condition: night
  - name: autumn
    condition: autumn
  - name: snow
    condition: snow
split:
  reference: null
  sampling_m: 1.0
  radius_m: 25.0
  buffer_m: 30.0
  shares:
    train: 0.5
    val: 0.1
    test: 0.4
  frame_window: 2
  frame_gap: 10
  pairs:
  - database: summer@region
    query: winter
  - database: summer
    query: winter
features:
  height: 480
  width: 640
  batch_size: 16
  workers: 2
  fast: false
  compile: true
  device: auto
  jitter_copies: 0
  backbones:
  - name: efficientnet_lite0
    weights: imagenet
train:
  backbones:
  - efficientnet_lite0
  d1:
  - 128
  d2:
  - 128
  d3:
  - 128
  variants:
  - c1
  epochs: 40
  batch_size: 32
  lr: 0.001
  seeds:
  - 43
  - 44
  - 45
  eval_every: 5
  fast: false
  device: auto
  processes: 1
  extra: []
evaluate:
  recall_at:
  - 1
  - 5
  - 10
  - 20
  keep_top: 5
  chunk: 1024
  histogram_bins: 100
  raw: true
  pooling:
  - gem
  - max
  - avg
  gem_p: 3.0
  pca_dims:
  - 256
  - 1024
  equal_dim: true
  netvlad: null
report:
  ablation_pair: summer__winter
  examples: 4
  paper_datasets:
    summer@region__winter: Nordland
