# made by `caevpr longrun start runs/real` from configs/real.yaml; do not edit here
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
  test_datasets:
  - kind: gardens_point
    root: ../shared/data/gardens_point_walking
    environment: campus
    traversals:
    - name: day_left
      condition: day left
    - name: day_right
      condition: day right
    - name: night_right
      condition: night right
  - kind: gardens_point
    root: ../shared/data/gardens_point_walking
    environment: campus, grayscale 64x32
    degrade:
      width: 64
      height: 32
      grayscale: true
    traversals:
    - name: day_left_64x32
      condition: day left, 64x32 grey
      folder: day_left
    - name: day_right_64x32
      condition: day right, 64x32 grey
      folder: day_right
    - name: night_right_64x32
      condition: night right, 64x32 grey
      folder: night_right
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
  dark_below: 20.0
  pairs:
  - database: summer@region
    query: winter
  - database: summer
    query: winter
  - database: summer@region
    query: winter@lit
  - database: day_left
    query: night_right
  - database: day_right
    query: night_right
  - database: day_left
    query: day_right
  - database: day_left_64x32
    query: night_right_64x32
  - database: day_right_64x32
    query: night_right_64x32
features:
  height: 480
  width: 640
  batch_size: 16
  workers: 2
  fast: false
  compile: true
  device: auto
  jitter_copies: 4
  backbones:
  - name: alexnet_caffenet
    weights: ../shared/weights/alexnet_imagenet_uoguelph
train:
  backbones:
  - alexnet_caffenet
  d1:
  - 128
  d2:
  - 128
  d3:
  - 128
  - 32
  variants:
  - c1
  epochs: 20
  batch_size: 32
  lr: 0.001
  seeds:
  - 43
  eval_every: 5
  fast: false
  device: auto
  processes: 1
  extra:
  - backbone: alexnet_caffenet
    d1: 128
    d2: 128
    d3: 128
    variant: c1
    seed: 44
  - backbone: alexnet_caffenet
    d1: 128
    d2: 128
    d3: 128
    variant: c1
    seed: 45
  - backbone: alexnet_caffenet
    d1: 128
    d2: 128
    d3: 12
    variant: c2
    seed: 43
  - backbone: alexnet_caffenet
    d1: 128
    d2: 128
    d3: 8
    variant: c1
    seed: 43
  - backbone: alexnet_caffenet
    d1: 128
    d2: 128
    d3: 512
    variant: c1
    seed: 43
  recipes:
  - recipe: authors
    backbone: alexnet_caffenet
    d1: 128
    d2: 128
    d3: 128
    variant: c1
    seed: 43
    batch_size: 128
    epochs: 50
    jitter: true
  - recipe: authors
    backbone: alexnet_caffenet
    d1: 128
    d2: 128
    d3: 128
    variant: c1
    seed: 44
    batch_size: 128
    epochs: 50
    jitter: true
  - recipe: authors
    backbone: alexnet_caffenet
    d1: 128
    d2: 128
    d3: 128
    variant: c1
    seed: 45
    batch_size: 128
    epochs: 50
    jitter: true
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
  - 64
  - 256
  - 1024
  - 2048
  equal_dim: true
  netvlad: null
report:
  ablation_pair: summer__winter
  examples: 4
  paper_datasets:
    summer@region__winter: Nordland
  differences:
  - cause: database size
    a:
      pair: summer@region__winter
      method: raw alexnet_caffenet
    b:
      pair: summer__winter
      method: raw alexnet_caffenet
  - cause: database size
    a:
      pair: summer@region__winter
      method: cae alexnet_caffenet 128-128-128_c1
    b:
      pair: summer__winter
      method: cae alexnet_caffenet 128-128-128_c1
  - cause: tunnel frames
    a:
      pair: summer@region__winter
      method: raw alexnet_caffenet
    b:
      pair: summer@region__winter@lit
      method: raw alexnet_caffenet
  - cause: tunnel frames
    a:
      pair: summer@region__winter
      method: cae alexnet_caffenet 128-128-128_c1
    b:
      pair: summer@region__winter@lit
      method: cae alexnet_caffenet 128-128-128_c1
  - cause: thumbnails
    a:
      pair: day_left__night_right
      method: raw alexnet_caffenet
    b:
      pair: day_left_64x32__night_right_64x32
      method: raw alexnet_caffenet
  - cause: thumbnails
    a:
      pair: day_left__night_right
      method: cae alexnet_caffenet 128-128-128_c1
    b:
      pair: day_left_64x32__night_right_64x32
      method: cae alexnet_caffenet 128-128-128_c1
  - cause: thumbnails
    a:
      pair: day_right__night_right
      method: raw alexnet_caffenet
    b:
      pair: day_right_64x32__night_right_64x32
      method: raw alexnet_caffenet
  - cause: thumbnails
    a:
      pair: day_right__night_right
      method: cae alexnet_caffenet 128-128-128_c1
    b:
      pair: day_right_64x32__night_right_64x32
      method: cae alexnet_caffenet 128-128-128_c1
  - cause: recipe
    a:
      pair: summer@region__winter
      method: cae alexnet_caffenet 128-128-128_c1
    b:
      pair: summer@region__winter
      method: cae alexnet_caffenet 128-128-128_c1_authors
  - cause: dimension
    a:
      pair: summer@region__winter
      method: cae alexnet_caffenet 128-128-128_c1_s43
    b:
      pair: summer@region__winter
      method: cae alexnet_caffenet 128-128-8_c1_s43
  - cause: dimension
    a:
      pair: summer@region__winter
      method: cae alexnet_caffenet 128-128-128_c1_s43
    b:
      pair: summer@region__winter
      method: cae alexnet_caffenet 128-128-32_c1_s43
  - cause: dimension
    a:
      pair: summer@region__winter
      method: cae alexnet_caffenet 128-128-128_c1_s43
    b:
      pair: summer@region__winter
      method: cae alexnet_caffenet 128-128-512_c1_s43
