# Parameters of the caevpr pipeline, grouped by the stage that reads them.
# Checked by src/caevpr/config/params.py before any work: an unknown key, a wrong type or an out-of-range
# value stops with a message naming the key. Try a variant without editing: dvc exp run -S split.buffer_m=40

data:                        # the dataset every stage after `demo` reads (only ever read)
  kind: robotcar_sdk         # <root>/<run>/stereo/centre/<timestamp>.png (Bayer GBRG) + <root>/<run>/gps/ins.csv
  root: data/demo            # written by the demo stage; point at a RobotCar download for real data
  environment: synthetic town
  skip_unreadable: false     # true: skip and count unreadable images instead of stopping
  traversals:                # folder under root, and its appearance condition (a label for tables)
    - {name: sun_cloud, condition: sun/cloud}
    - {name: night, condition: night}
    - {name: autumn, condition: autumn}
    - {name: snow, condition: snow}

demo:                        # the synthetic smoke-test town (not a benchmark)
  seed: 7
  blocks: 7                  # a blocks x blocks grid of city blocks
  block_m: 80.0
  street_m: 14.0             # kerb to kerb plus sidewalks
  route_m: 2000.0            # length of the route driven by every traversal
  frame_m: 10.0              # metres between rendered frames (4 x 206 frames; the run's time on 2 cores: docs/benchmarks.md)
  width: 640                 # the paper's input resolution
  height: 480
  gps_noise_m: 1.5           # slowly drifting GPS error of each traversal
  traversals:
    - {name: sun_cloud, condition: sun_cloud}
    - {name: night, condition: night}
    - {name: autumn, condition: autumn}
    - {name: snow, condition: snow}

split:
  reference: sun_cloud       # traversal whose route the regions are laid along
  sampling_m: 1.0            # keep one image per metre travelled (the paper)
  radius_m: 25.0             # a database image within this distance is a correct match (the paper)
  buffer_m: 30.0             # no training image within this distance of a val/test image
  shares: {train: 0.7, val: 0.1, test: 0.2}
  frame_window: 2            # frame-indexed datasets: correct within +-2 frames (the paper's Nordland)
  frame_gap: 10              # frame-indexed datasets: frames left out between regions
  dark_below: 20.0           # a pair `query: <name>@lit` leaves out images whose mean grey level (0-255) is below this (Nordland's tunnels)
  pairs:                     # the paper's RobotCar pairs: database vs query
    - {database: night, query: autumn}
    - {database: night, query: snow}
    - {database: sun_cloud, query: snow}
    - {database: sun_cloud, query: autumn}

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

train:                       # one CAE per combination of the lists below (a DVC matrix stage each)
  backbones: [efficientnet_lite0]  # each must be in features.backbones
  d1: [128]                  # channels of the three encoder blocks (the paper: 128, 128)
  d2: [128]
  d3: [32, 128]              # descriptor = d3 x 4 x 8: 1024-d and the paper's 4096-d
  variants: [c1]             # c1 = the paper's; c2 = Table 2's 3x3 stride-1 encoder
  epochs: 12                 # the paper: 50 (on ~24k maps); on the demo validation Recall@1 at epoch 12 was at least epoch 15's for both CAEs (e52a24f)
  batch_size: 32             # the paper: 128; 32 gives the small demo 4x the updates per epoch (see README)
  lr: 0.001                  # Adam (the paper)
  seeds: [43]                 # one CAE per seed (the authors' code: 43); several give Table 3 their mean and range
  eval_every: 3              # validation Recall@1/5 every 3 epochs (the authors' code: 5)
  fast: true                 # bf16 autocast for the CAE (false: fp32)
  device: auto               # cuda when visible, else cpu
  processes: 1               # > 1: DistributedDataParallel under torchrun (one per GPU; SyncBatchNorm on CUDA)
  extra: []                  # CAEs besides the lists' combinations, e.g. [{backbone: ..., d1: 128, d2: 128, d3: 128, variant: c1, seed: 44}]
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
  equal_dim: true            # and at every trained CAE's dimension: baselines of exactly the CAE's size
  whiten_caes: true          # beyond the paper: each c1 CAE's codes PCA-whitened (fitted on its training-region codes), at its size and 1024
  netvlad: null              # path of a Pitts30k NetVLAD checkpoint (OpenIBL); null: reported as not available

report:
  ablation_pair: night__snow # Table 2's pair (the paper: dbNight vs. qSnow)
  examples: 4                # queries shown with their retrievals in Figure 1
  paper_datasets: {}         # pair -> the paper's Table 3 dataset it reproduces, e.g. {night__snow: "RobotCar (dbNight vs. qSnow)"};
                             # empty: the demo town reproduces none, and the paper-vs-run table says so
