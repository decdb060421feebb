# Real Nordland (../shared/data/nordland_trimmed: summer and winter, 3576 frames each, 64x32 grayscale).
# Use it:  caevpr config configs/nordland.yaml && dvc repro
# The CAE is trained on the first half of the line (both seasons), validated on the next tenth, and tested
# with the winter frames of the last 40% (1420 queries, 10 frames of the region left out as a gap) two ways:
# against the summer frames of the same stretch (1420, the paper's protocol: 1415 against 1415) and against
# all 3576 summer frames (RobotCar's protocol: the whole reference traversal, 2.5x the distractors).
# Correct within 2 frames (the paper). Time on a 2-core CPU: see docs/benchmarks.md.

data:
  kind: nordland             # season folders of frame-numbered images (src/caevpr/datasets/nordland.py)
  root: ../shared/data/nordland_trimmed
  environment: train journey
  skip_unreadable: false
  traversals:
    - {name: summer, condition: summer}
    - {name: winter, condition: winter}

demo:                        # the synthetic smoke-test town (not a benchmark)
  seed: 7
  blocks: 7                  # a blocks x blocks grid of city blocks
  block_m: 80.0
  street_m: 14.0             # kerb to kerb plus sidewalks
  route_m: 2000.0            # length of the route driven by every traversal
  frame_m: 6.0               # metres between rendered frames
  width: 640                 # the paper's input resolution
  height: 480
  gps_noise_m: 1.5           # slowly drifting GPS error of each traversal
  traversals:
    - {name: sun_cloud, condition: sun_cloud}
    - {name: night, condition: night}
    - {name: autumn, condition: autumn}
    - {name: snow, condition: snow}


split:
  reference: null
  sampling_m: 1.0            # (positions only; Nordland is indexed by frame)
  radius_m: 25.0
  buffer_m: 30.0
  shares: {train: 0.5, val: 0.1, test: 0.4}
  frame_window: 2            # the paper: within 2 frames (the authors' code: [-3, 2])
  frame_gap: 10              # frames left out between regions (every frame here is 10 s of travel)
  dark_below: 20.0           # a pair `query: <name>@lit` leaves out images whose mean grey level (0-255) is below this (Nordland's tunnels)
  pairs:
    - {database: summer@region, query: winter}      # the paper's protocol: the summer frames of the query's region
    - {database: summer, query: winter}             # RobotCar's protocol: all summer frames

features:                    # backbone maps of every image the split uses, cached once (float16)
  height: 480                # input resolution (the paper: 480x640)
  width: 640
  batch_size: 16
  workers: 2                 # processes decoding images while the model runs
  fast: true                 # channels_last + bf16 autocast where the CPU/GPU has bf16 (false: fp32)
  compile: true              # fp32 on the CPU: torch.compile the backbone, one image at a time (EfficientNet-Lite0 5.2x in bench/features.py; needs g++)
  device: auto               # cuda when visible, else cpu
  jitter_copies: 0           # k > 0: a recipe with jitter trains on k colour-jittered copies of every training image (authors' code; not the paper)
  backbones:                 # name: vgg16 | alexnet | alexnet_matconvnet | efficientnet_lite0/1/2
    - {name: efficientnet_lite0, weights: imagenet}   # real ImageNet weights from PyPI: the offline default


train:
  backbones: [efficientnet_lite0]
  d1: [128]
  d2: [128]
  d3: [128]                  # 128 x 4 x 8 = 4096-d (the paper's Table 3); each more value adds ~45 min on 2 cores
  variants: [c1]
  epochs: 40                 # measured here: the CAE passes the raw map only after ~30 epochs on Nordland
  batch_size: 32
  lr: 0.001
  seeds: [43]               # one CAE per seed (the authors' code: 43); several give Table 3 their mean and range
  eval_every: 5
  fast: true
  device: auto
  processes: 1               # > 1: DistributedDataParallel under torchrun (the authors trained on several GPUs)
  extra: []                  # CAEs besides the lists' combinations (one stage each), e.g. more seeds of one
  recipes: []                # CAEs with a recipe of their own (one stage each), e.g. the authors' code's: [{recipe: authors, backbone: ..., d1: 128, d2: 128, d3: 128, variant: c1, seed: 43, batch_size: 128, epochs: 50, jitter: true}]

evaluate:                    # every descriptor scored on every test pair (one DVC stage per pair)
  recall_at: [1, 5, 10, 20]  # the paper: 1, 5, 10; the authors' code also 20
  keep_top: 5                # retrievals saved per query (Figure 1)
  chunk: 1024                # rows per chunk of the nearest-neighbour search: bounds its memory
  histogram_bins: 100        # L2-distance histograms over [0, 2] (Figure 6)
  raw: true                  # the raw backbone map, flattened and L2-normalised (the paper's AlexNet/VGG16 rows)
  pooling: [gem, max, avg]   # global pooling baselines the paper discusses
  gem_p: 3.0
  pca_dims: [256, 1024]      # PCA and PCA-whitening fitted on training maps (capped at their rank, N - 1)
  equal_dim: true            # and at the CAE's 4096 (PCA capped at the training maps' rank) and a random projection
  netvlad: null              # path of a Pitts30k NetVLAD checkpoint (OpenIBL); null: reported as not available


report:
  ablation_pair: summer__winter
  examples: 4
  paper_datasets: {summer@region__winter: Nordland}   # the pair under the paper's protocol
