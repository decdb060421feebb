# conda alternative to environment/setup.sh, with the same pins as requirements.txt. After creating it:
#   conda activate caevpr && pip install --no-deps -e . && python -m ipykernel install --sys-prefix --name caevpr
name: caevpr
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
    - -r requirements.txt
