# The caevpr pipeline. Every stage runs one notebook with papermill (python -m caevpr.notebook) and
# writes it, rendered, to reports/. Parameters: params.yaml. Reproduce everything: dvc repro
stages:
  demo:
    cmd: python -m caevpr.notebook notebooks/00_demo.ipynb
    deps:
      - notebooks/00_demo.ipynb
      - src/caevpr/notebook.py
      - src/caevpr/params.py
      - src/caevpr/demo.py
      - src/caevpr/robotcar.py
      - src/caevpr/images.py
      - src/caevpr/io.py
      - src/caevpr/plots.py
    params:
      - demo
    outs:
      - data/demo
      - reports/00_demo.ipynb:
          cache: false
      - reports/00_demo.html:
          cache: false

  split:
    cmd: python -m caevpr.notebook notebooks/01_split.ipynb
    deps:
      - notebooks/01_split.ipynb
      - src/caevpr/notebook.py
      - src/caevpr/params.py
      - src/caevpr/split.py
      - src/caevpr/data.py
      - src/caevpr/datasets.py
      - src/caevpr/robotcar.py
      - src/caevpr/images.py
      - src/caevpr/io.py
      - src/caevpr/plots.py
      - ${data.root}
    params:
      - data
      - split
    outs:
      - data/split
      - reports/01_split.ipynb:
          cache: false
      - reports/01_split.html:
          cache: false
      - reports/figures/fig4_route_split.png:
          cache: false
      - reports/figures/fig4_route_split.pdf:
          cache: false
      - reports/tables/table1_datasets.md:
          cache: false
      - reports/tables/table1_datasets.csv:
          cache: false

  features:
    cmd: python -m caevpr.notebook notebooks/02_features.ipynb
    deps:
      - notebooks/02_features.ipynb
      - src/caevpr/notebook.py
      - src/caevpr/params.py
      - src/caevpr/backbones.py
      - src/caevpr/features.py
      - src/caevpr/split.py
      - src/caevpr/data.py
      - src/caevpr/images.py
      - src/caevpr/io.py
      - data/split
      - ${data.root}              # the image contents, not only the paths in data/split
    params:
      - features
    outs:
      - data/features:
          persist: true           # kept across reruns: complete stores are reused, partial ones resumed
      - reports/02_features.ipynb:
          cache: false
      - reports/02_features.html:
          cache: false

  train:
    matrix:                       # one stage per configuration: train@<backbone>-<d1>-<d2>-<d3>-<variant>
      backbone: ${train.backbones}
      d1: ${train.d1}
      d2: ${train.d2}
      d3: ${train.d3}
      variant: ${train.variants}
    cmd: >-
      python -m caevpr.notebook notebooks/03_train.ipynb
      --suffix _${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}
      -p backbone ${item.backbone} -p d1 ${item.d1} -p d2 ${item.d2} -p d3 ${item.d3} -p variant ${item.variant}
    deps:
      - notebooks/03_train.ipynb
      - src/caevpr/notebook.py
      - src/caevpr/params.py
      - src/caevpr/train.py
      - src/caevpr/cae.py
      - src/caevpr/features.py
      - src/caevpr/retrieval.py
      - src/caevpr/metrics.py
      - src/caevpr/split.py
      - src/caevpr/data.py
      - src/caevpr/io.py
      - src/caevpr/plots.py
      - data/split
      - data/features/${item.backbone}-${features.height}x${features.width}
    params:                       # not the lists: adding a d3 must not retrain the others
      - train.epochs
      - train.batch_size
      - train.lr
      - train.seed
      - train.eval_every
      - train.fast
    outs:
      - data/models/${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}:
          persist: true           # the per-epoch checkpoint: a killed run resumes from it
      - reports/03_train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}.ipynb:
          cache: false
      - reports/03_train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}.html:
          cache: false
      - reports/figures/train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}.png:
          cache: false
      - reports/figures/train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}.pdf:
          cache: false
      - reports/train/${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}.csv:
          cache: false
      - reports/metrics/train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}.json:
          cache: false

metrics:
  - reports/metrics

plots:
  - training loss:
      template: linear
      x: epoch
      y:
        reports/train: [train_loss, val_loss]
  - validation recall:
      template: linear
      x: epoch
      y:
        reports/train: [val_r1, val_r5]
  - reports/figures/fig4_route_split.png
