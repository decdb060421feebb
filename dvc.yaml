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

plots:
  - reports/figures/fig4_route_split.png
