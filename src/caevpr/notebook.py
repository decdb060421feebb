"""Run one stage notebook with papermill and publish it, rendered, to `reports/` (.ipynb and .html).

Used by every stage in dvc.yaml: `python -m caevpr.notebook notebooks/01_split.ipynb [-p key value ...]`.
The rendered notebook is written under a temporary name and renamed only when it ran to the end, so a
failed run never leaves a report that looks complete (papermill keeps the failed copy as *.failed.ipynb).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

KERNEL = "caevpr"


def run(notebook: str | Path, out_dir: str | Path = "reports", parameters: dict | None = None, suffix: str = "") -> Path:
    import nbformat
    import papermill as pm
    from nbconvert import HTMLExporter

    notebook = Path(notebook)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)  # papermill does not create it
    target = out_dir / f"{notebook.stem}{suffix}.ipynb"
    tmp = out_dir / f".{target.name}.tmp.ipynb"
    failed = out_dir / f"{target.stem}.failed.ipynb"
    try:
        pm.execute_notebook(
            str(notebook), str(tmp), parameters=parameters or {}, kernel_name=KERNEL,
            cwd=os.getcwd(), progress_bar=False, log_output=True,
        )
    except BaseException:
        if tmp.exists():
            os.replace(tmp, failed)
        raise
    html, _ = HTMLExporter().from_notebook_node(nbformat.read(tmp, as_version=4))
    html_tmp = out_dir / f".{target.stem}.tmp.html"
    html_tmp.write_text(html, encoding="utf-8")
    os.replace(html_tmp, target.with_suffix(".html"))
    os.replace(tmp, target)
    failed.unlink(missing_ok=True)
    return target


def _value(text: str):
    import yaml

    return yaml.safe_load(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("notebook")
    ap.add_argument("-p", "--parameter", nargs=2, action="append", default=[], metavar=("NAME", "VALUE"))
    ap.add_argument("--out-dir", default="reports")
    ap.add_argument("--suffix", default="", help="appended to the rendered notebook's name (per-config stages)")
    args = ap.parse_args(argv)
    params = {k: _value(v) for k, v in args.parameter}
    print(f"running {args.notebook} -> {run(args.notebook, args.out_dir, params, args.suffix)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
