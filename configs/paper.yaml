# The paper's full configuration (CAE-VPR, Table 1 and Table 3): train on the RobotCar training region of
# five runs, evaluate the four RobotCar pairs, Nordland and UACampus; AlexNet and VGG16; d3 = 8 ... 512; 50 epochs.
# Use it:  caevpr config configs/paper.yaml && dvc repro
# That first checks every dataset folder and weights file below and lists all that are missing (with the
# path looked at) before anything runs; params.yaml is replaced only when nothing is missing.
# Put (or symlink) the datasets under datasets/ (ignored by git), or edit the roots. Sizes: ~24k training maps
# of 614,400 values (VGG16) are ~30 GB of float16 feature store; a GPU is advisable.

data:
  kind: robotcar_sdk         # as downloaded; the authors' layout (<run>/pr_dataset.csv + .jpg): robotcar_authors
  root: datasets/robotcar
  environment: urban
  skip_unreadable: false
  traversals:                # the paper's five runs (footnote of Table 1)
    - {name: 2014-12-09-13-21-02, condition: sun/cloud}
    - {name: 2014-12-10-18-10-50, condition: night}
    - {name: 2014-12-16-18-44-24, condition: night}   # the second night run: training region only
    - {name: 2014-11-18-13-20-12, condition: autumn}
    - {name: 2015-02-03-08-45-10, condition: snow}
  test_datasets:             # evaluation only: the CAE never trains on them (every image is a test image)
    - kind: nordland
      root: datasets/nordland  # summer/ and winter/ folders of frame-numbered images (or Reference/ Live/ GroundTruth.csv)
      environment: train journey
      traversals:
        - {name: summer, condition: summer}
        - {name: winter, condition: winter}
    - kind: uacampus
      root: datasets/uacampus  # database/images (night), query/images (day), gt.mat
      environment: campus
      traversals:
        - {name: night, condition: night}
        - {name: day, condition: day}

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
  reference: 2014-12-09-13-21-02
  sampling_m: 1.0            # one image per metre (the paper)
  radius_m: 25.0             # correct within 25 m (the paper)
  buffer_m: 30.0
  shares: {train: 0.7, val: 0.1, test: 0.2}
  frame_window: 2            # Nordland: within 2 frames (the paper)
  frame_gap: 10
  dark_below: 20.0           # a pair `query: <name>@lit` leaves out images whose mean grey level (0-255) is below this (Nordland's tunnels)
  pairs:                     # Table 1
    - {database: summer, query: winter}
    - {database: night, query: day}
    - {database: 2014-12-10-18-10-50, query: 2014-11-18-13-20-12}
    - {database: 2014-12-10-18-10-50, query: 2015-02-03-08-45-10}
    - {database: 2014-12-09-13-21-02, query: 2015-02-03-08-45-10}
    - {database: 2014-12-09-13-21-02, query: 2014-11-18-13-20-12}

features:
  height: 480                # the paper: 640x480
  width: 640
  batch_size: 16
  workers: 4
  fast: true
  compile: true              # fp32 CPU path only (CUDA and bf16 run eagerly): VGG16 1.3-1.6x, AlexNet 1.3x in bench/features.py
  device: auto
  jitter_copies: 0
  backbones:
    - {name: alexnet_matconvnet, weights: datasets/weights/imagenet-caffe-alex.mat}   # OursA: MatConvNet's AlexNet (vlfeat.org/matconvnet/pretrained)
    - {name: vgg16, weights: datasets/weights/vgg16_netvlad_pitts30k.pth}   # OursV used NetVLAD's VGG16 (OpenIBL checkpoint)

train:
  backbones: [alexnet_matconvnet, vgg16]
  d1: [128]
  d2: [128]
  d3: [8, 16, 32, 64, 128, 256, 512]   # 256-d ... 16384-d (Figure 5); 128 -> 4096-d (Table 3)
  variants: [c1, c2]         # c2: Table 2's 3x3 stride-1 encoder
  epochs: 50
  batch_size: 128
  lr: 0.001
  seeds: [43]               # one CAE per seed (the authors' code: 43); several give Table 3 their mean and range
  eval_every: 5              # the authors' code
  fast: true
  device: auto
  processes: 1               # > 1: DistributedDataParallel under torchrun (the authors trained on several GPUs)
  extra: []                  # CAEs besides the lists' combinations (one stage each), e.g. more seeds of one
  recipes: []                # CAEs with a recipe of their own (one stage each), e.g. the authors' code's: [{recipe: authors, backbone: ..., d1: 128, d2: 128, d3: 128, variant: c1, seed: 43, batch_size: 128, epochs: 50, jitter: true}]

evaluate:
  recall_at: [1, 5, 10, 20]
  keep_top: 5
  chunk: 1024
  histogram_bins: 100
  raw: true
  pooling: [gem, max, avg]
  gem_p: 3.0
  pca_dims: [256, 1024, 4096]
  equal_dim: true            # and a random projection at every CAE's dimension (the PCAs there are above)
  netvlad: datasets/weights/vgg16_netvlad_pitts30k.pth   # the paper's NetVLAD row, PCA-whitened to 4096-d

report:
  ablation_pair: 2014-12-10-18-10-50__2015-02-03-08-45-10   # Table 2: dbNight vs. qSnow
  examples: 4
  paper_datasets:
    summer__winter: Nordland
    night__day: UACampus
    2014-12-10-18-10-50__2014-11-18-13-20-12: RobotCar (dbNight vs. qAutumn)
    2014-12-10-18-10-50__2015-02-03-08-45-10: RobotCar (dbNight vs. qSnow)
    2014-12-09-13-21-02__2015-02-03-08-45-10: RobotCar (dbSunCloud vs. qSnow)
    2014-12-09-13-21-02__2014-11-18-13-20-12: RobotCar (dbSunCloud vs. qAutumn)
