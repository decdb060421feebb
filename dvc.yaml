# The caevpr pipeline. Every stage runs one notebook with papermill (python -m caevpr.run.notebook) and
# writes it, rendered, to reports/. Parameters: params.yaml. Reproduce everything: dvc repro
stages:
  demo:
    cmd: python -m caevpr.run.notebook notebooks/00_demo.ipynb
    deps:
      - notebooks/00_demo.ipynb
      - src/caevpr/run/atomic.py
      - src/caevpr/run/machine.py
      - src/caevpr/run/notebook.py
      - src/caevpr/run/progress.py
      - src/caevpr/run/provenance.py
      - src/caevpr/datasets/images.py
      - src/caevpr/datasets/reader.py
      - src/caevpr/datasets/robotcar.py
      - src/caevpr/datasets/town.py
      - src/caevpr/datasets/traversal.py
      - src/caevpr/retrieval/search.py
      - src/caevpr/models/alexnet_weights.py
      - src/caevpr/models/backbones.py
      - src/caevpr/models/cae.py
      - src/caevpr/models/cae_name.py
      - src/caevpr/models/pooling.py
      - src/caevpr/config/data.py
      - src/caevpr/config/demo.py
      - src/caevpr/config/evaluate.py
      - src/caevpr/config/features.py
      - src/caevpr/config/params.py
      - src/caevpr/config/report.py
      - src/caevpr/config/section.py
      - src/caevpr/config/split.py
      - src/caevpr/config/train.py
      - src/caevpr/report/figures.py
      - src/caevpr/report/output.py
    params:
      - demo
      - data.root                 # rendered only when data.root is data/demo (else a note: town.skip)
    outs:
      - data/demo
      - reports/00_demo.ipynb:
          cache: false
      - reports/00_demo.html:
          cache: false
      - reports/provenance/00_demo.json:
          cache: false

  split:
    cmd: python -m caevpr.run.notebook notebooks/01_split.ipynb
    deps:
      - notebooks/01_split.ipynb
      - src/caevpr/run/atomic.py
      - src/caevpr/run/machine.py
      - src/caevpr/run/notebook.py
      - src/caevpr/run/progress.py
      - src/caevpr/run/provenance.py
      - src/caevpr/datasets/gardens_point.py
      - src/caevpr/datasets/images.py
      - src/caevpr/datasets/nordland.py
      - src/caevpr/datasets/reader.py
      - src/caevpr/datasets/registry.py
      - src/caevpr/datasets/robotcar.py
      - src/caevpr/datasets/split.py
      - src/caevpr/datasets/traversal.py
      - src/caevpr/datasets/uacampus.py
      - src/caevpr/datasets/utm_folders.py
      - src/caevpr/datasets/vpr_bench.py
      - src/caevpr/retrieval/search.py
      - src/caevpr/models/alexnet_weights.py
      - src/caevpr/models/backbones.py
      - src/caevpr/models/cae.py
      - src/caevpr/models/cae_name.py
      - src/caevpr/models/pooling.py
      - src/caevpr/config/data.py
      - src/caevpr/config/demo.py
      - src/caevpr/config/evaluate.py
      - src/caevpr/config/features.py
      - src/caevpr/config/params.py
      - src/caevpr/config/report.py
      - src/caevpr/config/section.py
      - src/caevpr/config/split.py
      - src/caevpr/config/train.py
      - src/caevpr/report/figures.py
      - src/caevpr/report/output.py
      - ${data.root}              # (data.test_datasets' roots are tracked through the data params only)
    params:
      - data
      - split
    outs:
      - data/split
      - reports/01_split.ipynb:
          cache: false
      - reports/01_split.html:
          cache: false
      - reports/provenance/01_split.json:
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
    cmd: python -m caevpr.run.notebook notebooks/02_features.ipynb
    deps:
      - notebooks/02_features.ipynb
      - src/caevpr/run/atomic.py
      - src/caevpr/run/machine.py
      - src/caevpr/run/notebook.py
      - src/caevpr/run/progress.py
      - src/caevpr/run/provenance.py
      - src/caevpr/datasets/images.py
      - src/caevpr/datasets/reader.py
      - src/caevpr/datasets/split.py
      - src/caevpr/datasets/traversal.py
      - src/caevpr/retrieval/search.py
      - src/caevpr/models/alexnet_weights.py
      - src/caevpr/models/backbones.py
      - src/caevpr/models/cae.py
      - src/caevpr/models/cae_name.py
      - src/caevpr/models/pooling.py
      - src/caevpr/store/extract.py
      - src/caevpr/store/features.py
      - src/caevpr/config/data.py
      - src/caevpr/config/demo.py
      - src/caevpr/config/evaluate.py
      - src/caevpr/config/features.py
      - src/caevpr/config/params.py
      - src/caevpr/config/report.py
      - src/caevpr/config/section.py
      - src/caevpr/config/split.py
      - src/caevpr/config/train.py
      - src/caevpr/stages/features.py
      - src/caevpr/report/output.py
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
      - reports/provenance/02_features.json:
          cache: false

  train:
    matrix:                       # one stage per configuration: train@<backbone>-<d1>-<d2>-<d3>-<variant>-<seed>
      backbone: ${train.backbones}
      d1: ${train.d1}
      d2: ${train.d2}
      d3: ${train.d3}
      variant: ${train.variants}
      seed: ${train.seeds}
    cmd: &train_cmd >-
      python -m caevpr.run.notebook notebooks/03_train.ipynb
      --suffix _${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_s${item.seed}
      -p backbone ${item.backbone} -p d1 ${item.d1} -p d2 ${item.d2} -p d3 ${item.d3} -p variant ${item.variant}
      -p seed ${item.seed}
    deps: &train_deps
      - notebooks/03_train.ipynb
      - src/caevpr/run/atomic.py
      - src/caevpr/run/machine.py
      - src/caevpr/run/notebook.py
      - src/caevpr/run/progress.py
      - src/caevpr/run/provenance.py
      - src/caevpr/datasets/images.py
      - src/caevpr/datasets/reader.py
      - src/caevpr/datasets/split.py
      - src/caevpr/datasets/traversal.py
      - src/caevpr/retrieval/metrics.py
      - src/caevpr/retrieval/search.py
      - src/caevpr/models/alexnet_weights.py
      - src/caevpr/models/backbones.py
      - src/caevpr/models/cae.py
      - src/caevpr/models/cae_name.py
      - src/caevpr/models/gram.py
      - src/caevpr/models/pca.py
      - src/caevpr/models/pooling.py
      - src/caevpr/store
      - src/caevpr/config/data.py
      - src/caevpr/config/demo.py
      - src/caevpr/config/evaluate.py
      - src/caevpr/config/features.py
      - src/caevpr/config/params.py
      - src/caevpr/config/report.py
      - src/caevpr/config/section.py
      - src/caevpr/config/split.py
      - src/caevpr/config/train.py
      - src/caevpr/methods/cae.py
      - src/caevpr/methods/cae_whiten.py
      - src/caevpr/methods/context.py
      - src/caevpr/methods/method.py
      - src/caevpr/stages/train.py
      - src/caevpr/report/figures.py
      - src/caevpr/report/output.py
      - src/caevpr/release/modelcard.py
      - data/split
      - data/features/${item.backbone}-${features.height}x${features.width}
    params: &train_params         # not the lists: adding a d3 or a seed must not retrain the others
      - train.epochs
      - train.batch_size
      - train.lr
      - train.eval_every
      - train.fast
      - train.device
      - train.processes
      - features.jitter_copies
    outs: &train_outs
      - data/models/${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_s${item.seed}:
          persist: true           # the per-epoch checkpoint: a killed run resumes from it
      - reports/03_train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_s${item.seed}.ipynb:
          cache: false
      - reports/03_train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_s${item.seed}.html:
          cache: false
      - reports/provenance/03_train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_s${item.seed}.json:
          cache: false
      - reports/figures/train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_s${item.seed}.pdf:
          cache: false
      - reports/metrics/train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_s${item.seed}.json:
          cache: false
      - reports/train/${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_s${item.seed}.csv:
          cache: false            # per-epoch history (dvc plots show: every configuration in the report's chart)
    plots: &train_plots           # dvc plots show: the curves figure
      - reports/figures/train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_s${item.seed}.png:
          cache: false

  train_extra:                    # the same, for each CAE of train.extra (e.g. more seeds of one configuration)
    foreach: ${train.extra}
    do:
      cmd: *train_cmd
      deps: *train_deps
      params: *train_params
      outs: *train_outs
      plots: *train_plots

  train_recipe:                   # the same, for each CAE of train.recipes (its own batch, epochs, colour jitter)
    foreach: ${train.recipes}
    do:
      cmd: >-
        python -m caevpr.run.notebook notebooks/03_train.ipynb
        --suffix _${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_${item.recipe}_s${item.seed}
        -p backbone ${item.backbone} -p d1 ${item.d1} -p d2 ${item.d2} -p d3 ${item.d3} -p variant ${item.variant}
        -p seed ${item.seed} -p recipe ${item.recipe}
      deps: *train_deps
      params: *train_params
      outs:
        - data/models/${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_${item.recipe}_s${item.seed}:
            persist: true
        - reports/03_train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_${item.recipe}_s${item.seed}.ipynb:
            cache: false
        - reports/03_train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_${item.recipe}_s${item.seed}.html:
            cache: false
        - reports/provenance/03_train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_${item.recipe}_s${item.seed}.json:
            cache: false
        - reports/figures/train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_${item.recipe}_s${item.seed}.pdf:
            cache: false
        - reports/metrics/train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_${item.recipe}_s${item.seed}.json:
            cache: false
        - reports/train/${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_${item.recipe}_s${item.seed}.csv:
            cache: false
      plots:
        - reports/figures/train_${item.backbone}_${item.d1}-${item.d2}-${item.d3}_${item.variant}_${item.recipe}_s${item.seed}.png:
            cache: false

  baselines:
    cmd: python -m caevpr.run.notebook notebooks/04_baselines.ipynb
    deps:
      - notebooks/04_baselines.ipynb
      - src/caevpr/run/atomic.py
      - src/caevpr/run/machine.py
      - src/caevpr/run/notebook.py
      - src/caevpr/run/progress.py
      - src/caevpr/run/provenance.py
      - src/caevpr/datasets/images.py
      - src/caevpr/datasets/reader.py
      - src/caevpr/datasets/split.py
      - src/caevpr/datasets/traversal.py
      - src/caevpr/retrieval/search.py
      - src/caevpr/models
      - src/caevpr/store/checkpoints.py
      - src/caevpr/store/features.py
      - src/caevpr/store/mapsets.py
      - src/caevpr/store/scores.py
      - src/caevpr/config/data.py
      - src/caevpr/config/demo.py
      - src/caevpr/config/evaluate.py
      - src/caevpr/config/features.py
      - src/caevpr/config/params.py
      - src/caevpr/config/report.py
      - src/caevpr/config/section.py
      - src/caevpr/config/split.py
      - src/caevpr/config/train.py
      - src/caevpr/methods
      - src/caevpr/stages/baselines.py
      - data/split
      - data/features
    params:                       # the PCA dimensions: evaluate.pca_dims and, with equal_dim, every CAE's
      - evaluate.pca_dims
      - evaluate.equal_dim
      - features.height
      - features.width
      - train.backbones
      - train.d3
      - train.variants
      - train.extra
      - train.recipes
    outs:
      - data/baselines
      - reports/04_baselines.ipynb:
          cache: false
      - reports/04_baselines.html:
          cache: false
      - reports/provenance/04_baselines.json:
          cache: false

  evaluate:
    foreach: ${split.pairs}       # one stage per pair: evaluate@0, evaluate@1, ... (in split.pairs order)
    do:
      cmd: >-
        python -m caevpr.run.notebook notebooks/05_evaluate.ipynb --suffix _${item.database}__${item.query}
        -p database ${item.database} -p query ${item.query}
      deps:
        - notebooks/05_evaluate.ipynb
        - src/caevpr/run/atomic.py
        - src/caevpr/run/machine.py
        - src/caevpr/run/notebook.py
        - src/caevpr/run/progress.py
        - src/caevpr/run/provenance.py
        - src/caevpr/datasets/images.py
        - src/caevpr/datasets/reader.py
        - src/caevpr/datasets/split.py
        - src/caevpr/datasets/traversal.py
        - src/caevpr/retrieval
        - src/caevpr/models
        - src/caevpr/store/checkpoints.py
        - src/caevpr/store/features.py
        - src/caevpr/store/mapsets.py
        - src/caevpr/store/scores.py
        - src/caevpr/config/data.py
        - src/caevpr/config/demo.py
        - src/caevpr/config/evaluate.py
        - src/caevpr/config/features.py
        - src/caevpr/config/params.py
        - src/caevpr/config/report.py
        - src/caevpr/config/section.py
        - src/caevpr/config/split.py
        - src/caevpr/config/train.py
        - src/caevpr/methods
        - src/caevpr/stages/evaluate.py
        - data/split
        - data/features
        - data/baselines
        - data/models
      params:
        - evaluate
        - features.backbones
        - train.backbones
        - train.d1
        - train.d2
        - train.d3
        - train.variants
        - train.extra
        - train.recipes
      outs:
        - data/scores/${item.database}__${item.query}:
            cache: false
            persist: true         # each method's scores, saved as computed: a stopped evaluation resumes method by method
        - reports/eval/${item.database}__${item.query}:
            cache: false
        - reports/05_evaluate_${item.database}__${item.query}.ipynb:
            cache: false
        - reports/05_evaluate_${item.database}__${item.query}.html:
            cache: false
        - reports/provenance/05_evaluate_${item.database}__${item.query}.json:
            cache: false
        - reports/plots/${item.database}__${item.query}/distances.csv:
            cache: false
      metrics:
        - reports/metrics/eval_${item.database}__${item.query}.json:
            cache: false
      plots:                      # dvc plots show: one chart per pair, a line per method
        - reports/plots/${item.database}__${item.query}/pr.csv:
            x: recall
            y: precision
            template: by_method   # .dvc/plots/by_method.json: colour by the method column, no smoothing
            title: precision-recall of the top-1 decisions, ${item.database} vs ${item.query}
            cache: false

  report:
    cmd: python -m caevpr.run.notebook notebooks/06_report.ipynb
    deps:
      - notebooks/06_report.ipynb
      - src/caevpr/run/atomic.py
      - src/caevpr/run/machine.py
      - src/caevpr/run/notebook.py
      - src/caevpr/run/progress.py
      - src/caevpr/run/provenance.py
      - src/caevpr/datasets/images.py
      - src/caevpr/datasets/reader.py
      - src/caevpr/datasets/split.py
      - src/caevpr/datasets/traversal.py
      - src/caevpr/retrieval/search.py
      - src/caevpr/retrieval/stats.py
      - src/caevpr/models
      - src/caevpr/store/checkpoints.py
      - src/caevpr/store/features.py
      - src/caevpr/store/mapsets.py
      - src/caevpr/store/scores.py
      - src/caevpr/config/data.py
      - src/caevpr/config/demo.py
      - src/caevpr/config/evaluate.py
      - src/caevpr/config/features.py
      - src/caevpr/config/params.py
      - src/caevpr/config/report.py
      - src/caevpr/config/section.py
      - src/caevpr/config/split.py
      - src/caevpr/config/train.py
      - src/caevpr/methods
      - src/caevpr/report
      - data/split
      - reports/eval
      - reports/plots
      - reports/metrics
      - reports/train
      - reports/tables/table1_datasets.md
      - reports/tables/table1_datasets.csv
    params:
      - report
      - data                      # captions and figure titles name every dataset (data.test_datasets too)
    outs:
      - reports/06_report.ipynb:
          cache: false
      - reports/06_report.html:
          cache: false
      - reports/provenance/06_report.json:
          cache: false
      - reports/tables/table2_ablation.md:
          cache: false
      - reports/tables/table2_ablation.csv:
          cache: false
      - reports/tables/table3_results.md:
          cache: false
      - reports/tables/table3_results.csv:
          cache: false
      - reports/tables/paper_vs_run.md:
          cache: false
      - reports/tables/paper_vs_run.csv:
          cache: false
      - reports/tables/differences.md:
          cache: false
      - reports/tables/differences.csv:
          cache: false
      - reports/tables/comparisons.md:
          cache: false
      - reports/tables/comparisons.csv:
          cache: false
      - reports/tables/claims.md:
          cache: false
      - reports/tables/claims.csv:
          cache: false
      - reports/tables/headline.md:
          cache: false
      - reports/tables/headline.csv:
          cache: false
      - reports/index.html:
          cache: false
      - reports/figures/fig1_examples.jpg:
          cache: false
      - reports/figures/fig5_ap_vs_dimension.png:
          cache: false
      - reports/figures/fig5_ap_vs_dimension.pdf:
          cache: false
      - reports/figures/fig6_distance_distributions.png:
          cache: false
      - reports/figures/fig6_distance_distributions.pdf:
          cache: false
      - reports/figures/fig7_precision_recall.png:
          cache: false
      - reports/figures/fig7_precision_recall.pdf:
          cache: false
    plots:
      - reports/tables/validation_curves.csv:   # dvc plots show: validation Recall@1 of every CAE configuration
          x: epoch
          y: val_r1
          template: by_configuration
          title: validation Recall@1 per epoch (0 = untrained) of every CAE configuration
          cache: false

metrics:
  - reports/metrics

plots:
  - reports/figures/fig4_route_split.png
  - reports/figures/fig5_ap_vs_dimension.png
  - reports/figures/fig6_distance_distributions.png
  - reports/figures/fig7_precision_recall.png
  - reports/figures/fig1_examples.jpg
