# The paper's protocol on the real data and weights that are here: the CAE is trained, without labels, on
# real AlexNet conv5 maps (ImageNet weights, ../shared/weights/alexnet_imagenet_uoguelph) of the Nordland
# training region (both seasons, 64x32 frames resized to the paper's 480x640), then tested without retraining
# on the Nordland test pair and on Gardens Point Walking (day/night and left/right, the stand-in for the
# paper's UACampus campus), as the paper trains on RobotCar and tests on Nordland and UACampus.
# Use it:  caevpr config configs/real.yaml && dvc repro
# CAEs: OursA 128-128-128 c1 (4096-d) from 3 seeds; 128-128-32 c1 (1024-d), the c2 variant and Figure 5's ends
# (256-d, 16384-d) from one seed each; the authors' recipe (batch 128, 50 epochs, colour jitter) from three. Every
# baseline on the same maps; Gardens Point also as 64x32 grey thumbnails, Nordland also without its tunnel frames,
# and each cause of a difference from the paper measured (report.differences). Time on 2 cores: docs/benchmarks.md.

data:
  kind: nordland             # season folders of frame-numbered images (src/caevpr/datasets/nordland.py)
  root: ../shared/data/nordland_trimmed
  environment: train journey
  skip_unreadable: false
  traversals:
    - {name: summer, condition: summer}
    - {name: winter, condition: winter}
  test_datasets:             # evaluation only: every image is a test image, the CAE never trains on them
    - kind: gardens_point    # day_left/, day_right/, night_right/ of Image000.jpg ... (src/caevpr/datasets/gardens_point.py)
      root: ../shared/data/gardens_point_walking
      environment: campus
      traversals:
        - {name: day_left, condition: day left}
        - {name: day_right, condition: day right}
        - {name: night_right, condition: night right}
    - kind: gardens_point    # the same images degraded to what the Nordland copy is (grayscale 64x32): what thumbnails cost
      root: ../shared/data/gardens_point_walking
      environment: campus, grayscale 64x32
      degrade: {width: 64, height: 32, grayscale: true}
      traversals:
        - {name: day_left_64x32, condition: "day left, 64x32 grey", folder: day_left}
        - {name: day_right_64x32, condition: "day right, 64x32 grey", folder: day_right}
        - {name: night_right_64x32, condition: "night right, 64x32 grey", folder: night_right}

demo:                        # the synthetic smoke-test town (not a benchmark; not rendered for this configuration)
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
    - {name: sun_cloud, condition: sun_cloud}
    - {name: night, condition: night}
    - {name: autumn, condition: autumn}
    - {name: snow, condition: snow}

split:
  reference: null
  sampling_m: 1.0            # (positions only; both datasets are indexed by frame)
  radius_m: 25.0
  buffer_m: 30.0
  shares: {train: 0.5, val: 0.1, test: 0.4}   # of the Nordland line: train on the first half (configs/nordland.yaml)
  frame_window: 2            # the paper's Nordland: within 2 frames; Gardens Point: within 2 places (VPR-Bench's)
  frame_gap: 10              # frames left out between regions
  dark_below: 20.0           # a pair `query: <name>@lit` leaves out images whose mean grey level (0-255) is below this (Nordland's tunnels)
  pairs:
    - {database: summer@region, query: winter}      # Nordland, the paper's protocol: 1420 winter queries against the 1420 summer frames of the test region
    - {database: summer, query: winter}             # Nordland, RobotCar's protocol: the same queries against all 3576 summer frames
    - {database: summer@region, query: winter@lit}  # the paper's protocol without the tunnel frames (mean grey below split.dark_below)
    - {database: day_left, query: night_right}      # day/night and a lateral shift: the hard one
    - {database: day_right, query: night_right}     # day/night only
    - {database: day_left, query: day_right}        # viewpoint only
    - {database: day_left_64x32, query: night_right_64x32}    # the day/night pairs again, on 64x32 grey thumbnails
    - {database: day_right_64x32, query: night_right_64x32}

features:
  height: 480                # the paper's 480x640: AlexNet conv5 256x28x38 = 272,384-d
  width: 640
  batch_size: 16
  workers: 2
  fast: true                 # bf16 autocast where the CPU/GPU has bf16 (false: fp32)
  compile: true              # fp32 on the CPU: torch.compile the backbone (AlexNet 1.3x in bench/features.py; needs g++)
  device: auto
  jitter_copies: 4           # colour-jittered copies of each training image, for the authors' recipe (train.recipes): 4 x 1.95 GB while it trains
  backbones:                 # the real ImageNet AlexNet, in the layer order it was trained in (docs/method.md)
    - {name: alexnet_caffenet, weights: ../shared/weights/alexnet_imagenet_uoguelph}

train:
  backbones: [alexnet_caffenet]
  d1: [128]
  d2: [128]
  d3: [128, 32]              # 128 x 4 x 8 = 4096-d (Table 3) and 32 x 4 x 8 = 1024-d (Figure 5)
  variants: [c1]
  epochs: 20                 # the paper: 50. The full run's first CAE: validation R@1 0.382 untrained, 0.534 at epoch 5,
                             # 0.555 at 10 (docs/results.md); 20 keeps five CAEs within about 6 h on 2 cores
  batch_size: 32
  lr: 0.001
  seeds: [43]
  eval_every: 5
  fast: true
  device: auto
  processes: 1
  extra:                     # two more seeds of the 4096-d c1 CAE (Table 3's mean and range), and c2 (Table 2)
    - {backbone: alexnet_caffenet, d1: 128, d2: 128, d3: 128, variant: c1, seed: 44}
    - {backbone: alexnet_caffenet, d1: 128, d2: 128, d3: 128, variant: c1, seed: 45}
    - {backbone: alexnet_caffenet, d1: 128, d2: 128, d3: 12, variant: c2, seed: 43}    # 12 x 22 x 32 = 8448-d, the paper's c2 (Table 2)
    - {backbone: alexnet_caffenet, d1: 128, d2: 128, d3: 8, variant: c1, seed: 43}     # Figure 5's ends: 8 x 4 x 8 = 256-d
    - {backbone: alexnet_caffenet, d1: 128, d2: 128, d3: 512, variant: c1, seed: 43}   # and 512 x 4 x 8 = 16384-d
  recipes:                   # the authors' code's training: batch 128, 50 epochs, ColorJitter on every image every epoch;
                             # three seeds: with one, its AP difference from the 4096-d CAE lay within that CAE's seed range
    - {recipe: authors, backbone: alexnet_caffenet, d1: 128, d2: 128, d3: 128, variant: c1, seed: 43, batch_size: 128, epochs: 50, jitter: true}
    - {recipe: authors, backbone: alexnet_caffenet, d1: 128, d2: 128, d3: 128, variant: c1, seed: 44, batch_size: 128, epochs: 50, jitter: true}
    - {recipe: authors, backbone: alexnet_caffenet, d1: 128, d2: 128, d3: 128, variant: c1, seed: 45, batch_size: 128, epochs: 50, jitter: true}

evaluate:
  recall_at: [1, 5, 10, 20]
  keep_top: 5
  chunk: 1024
  histogram_bins: 100
  raw: true                  # raw AlexNet conv5, flattened and L2-normalised (the paper's AlexNet row)
  pooling: [gem, max, avg]
  gem_p: 3.0
  pca_dims: [64, 256, 1024, 2048]   # and with equal_dim every CAE's dimension: a CAE's rival is the best of them on validation AP
  equal_dim: true            # PCA, PCA-whitening and a random projection at each CAE's dimension
  netvlad: null              # no Pitts30k NetVLAD checkpoint here: reported as not available

report:
  ablation_pair: summer__winter   # Table 2 on Nordland (1420 queries, all summer frames; the paper: dbNight vs. qSnow)
  examples: 4
  paper_datasets: {summer@region__winter: Nordland}   # the paper's protocol; Gardens Point is none of the paper's datasets (UACampus is not here)
  differences:               # why the numbers are not the paper's: each cause measured as B minus A (docs/evaluation.md)
    - {cause: database size, a: {pair: summer@region__winter, method: raw alexnet_caffenet}, b: {pair: summer__winter, method: raw alexnet_caffenet}}
    - {cause: database size, a: {pair: summer@region__winter, method: cae alexnet_caffenet 128-128-128_c1}, b: {pair: summer__winter, method: cae alexnet_caffenet 128-128-128_c1}}
    - {cause: tunnel frames, a: {pair: summer@region__winter, method: raw alexnet_caffenet}, b: {pair: summer@region__winter@lit, method: raw alexnet_caffenet}}
    - {cause: tunnel frames, a: {pair: summer@region__winter, method: cae alexnet_caffenet 128-128-128_c1}, b: {pair: summer@region__winter@lit, method: cae alexnet_caffenet 128-128-128_c1}}
    - {cause: thumbnails, a: {pair: day_left__night_right, method: raw alexnet_caffenet}, b: {pair: day_left_64x32__night_right_64x32, method: raw alexnet_caffenet}}
    - {cause: thumbnails, a: {pair: day_left__night_right, method: cae alexnet_caffenet 128-128-128_c1}, b: {pair: day_left_64x32__night_right_64x32, method: cae alexnet_caffenet 128-128-128_c1}}
    - {cause: thumbnails, a: {pair: day_right__night_right, method: raw alexnet_caffenet}, b: {pair: day_right_64x32__night_right_64x32, method: raw alexnet_caffenet}}
    - {cause: thumbnails, a: {pair: day_right__night_right, method: cae alexnet_caffenet 128-128-128_c1}, b: {pair: day_right_64x32__night_right_64x32, method: cae alexnet_caffenet 128-128-128_c1}}
    - {cause: recipe, a: {pair: summer@region__winter, method: cae alexnet_caffenet 128-128-128_c1}, b: {pair: summer@region__winter, method: cae alexnet_caffenet 128-128-128_c1_authors}}
    - {cause: dimension, a: {pair: summer@region__winter, method: cae alexnet_caffenet 128-128-128_c1_s43}, b: {pair: summer@region__winter, method: cae alexnet_caffenet 128-128-8_c1_s43}}
    - {cause: dimension, a: {pair: summer@region__winter, method: cae alexnet_caffenet 128-128-128_c1_s43}, b: {pair: summer@region__winter, method: cae alexnet_caffenet 128-128-32_c1_s43}}
    - {cause: dimension, a: {pair: summer@region__winter, method: cae alexnet_caffenet 128-128-128_c1_s43}, b: {pair: summer@region__winter, method: cae alexnet_caffenet 128-128-512_c1_s43}}
