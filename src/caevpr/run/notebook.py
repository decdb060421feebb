"""Run one stage notebook with papermill and publish it, rendered, to `reports/` (.ipynb and .html).

Used by every stage in dvc.yaml: `python -m caevpr.run.notebook notebooks/01_split.ipynb [-p key value ...]`.
The rendered notebook is written under a temporary name and renamed only when it ran to the end, so a
failed run never leaves a report that looks complete (papermill keeps the failed copy as *.failed.ipynb).
Beside it, `reports/provenance/<notebook>.json` records the commit, the package versions and the device that
ran it (`provenance`; a DVC output, so dvc.lock tracks it; no timestamps, so two runs of one commit on one machine give the
same bytes).
Every stage notebook starts with `notebook.setup()`, so it also runs cell by cell in JupyterLab, whose kernels
start in `notebooks/`: paths are resolved from the repository root, as under DVC.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from . import provenance

KERNEL = "caevpr"


def repository_root(start: str | Path = ".") -> Path | None:
    """The nearest folder at or above `start` that holds dvc.yaml (the repository root); None if there is none."""
    here = Path(start).resolve()
    return next((d for d in (here, *here.parents) if (d / "dvc.yaml").is_file()), None)


def setup() -> Path:
    """The first call of every stage notebook: work from the repository root (a JupyterLab kernel starts in
    `notebooks/`; under DVC this changes nothing), and keep library warnings that carry this machine's paths
    (tqdm's "IProgress not found", raised when torch.hub imports tqdm.auto) out of the rendered notebook.
    Returns the root."""
    import warnings

    from tqdm import TqdmWarning

    warnings.filterwarnings("ignore", category=TqdmWarning)
    _quiet_shutdown_interrupt()
    root = repository_root()
    if root is None:
        raise FileNotFoundError(f"no dvc.yaml in {Path.cwd()} or above it: open the notebook inside a caevpr "
                                "repository (notebooks/ or its root)")
    os.chdir(root)
    return root


def _is_shutdown_interrupt(record) -> bool:
    return record.getMessage().startswith("KeyboardInterrupt caught in kernel")


def _quiet_shutdown_interrupt() -> None:
    """jupyter_client interrupts (SIGINT) a kernel just before shutting it down at the end of every notebook;
    when that lands while the kernel is handling a message, ipykernel logs "KeyboardInterrupt caught in
    kernel." at ERROR on the terminal, about nothing. Drop exactly that record (a cell interrupted while
    running still fails its notebook: papermill raises it)."""
    try:
        from ipykernel.kernelapp import IPKernelApp
    except ImportError:
        return
    if IPKernelApp.initialized():
        IPKernelApp.instance().log.addFilter(lambda record: not _is_shutdown_interrupt(record))


def tidy(nb) -> None:
    """Make a run notebook readable as a report: merge each cell's stream outputs and keep only the last state
    of carriage-return updates (a progress bar's final line), and drop outputs left blank (a bar with
    leave=False)."""
    from nbconvert.preprocessors import CoalesceStreamsPreprocessor

    CoalesceStreamsPreprocessor().preprocess(nb, {})
    for cell in nb.cells:
        if "outputs" in cell:
            cell.outputs = [o for o in cell.outputs if not (o.output_type == "stream" and not o.text.strip())]


# errors raised in a stage notebook whose message names the fault and what to do (caevpr.run.atomic.DiskFull)
STOPS = ("DiskFull",)


def kernel_config(sockets: str):
    """The kernel talks to papermill over Unix sockets in the private folder `sockets` (IPC), not local TCP
    ports: nothing else on the machine can connect, and ipykernel has no reason to warn about unencrypted TCP."""
    from traitlets.config import Config

    c = Config()
    c.KernelManager.transport = "ipc"
    c.KernelManager.ip = os.path.join(sockets, "kernel")
    return c


def start_provenance() -> subprocess.Popen:
    """`provenance.provenance()` as JSON, made by a second process while the notebook runs: it imports torch
    for the machine's facts (3 s), on the core that the kernel's single-threaded start leaves idle."""
    return subprocess.Popen([sys.executable, "-m", provenance.__name__], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def finish_provenance(recording: subprocess.Popen) -> str:
    out, err = recording.communicate()
    if recording.returncode != 0:
        raise RuntimeError(f"recording the stage's provenance failed (python -m {provenance.__name__}):\n{err}")
    return out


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
    sockets = tempfile.mkdtemp(prefix="caevpr-kernel-")
    recording = start_provenance()
    try:
        pm.execute_notebook(
            str(notebook), str(tmp), parameters=parameters or {}, kernel_name=KERNEL,
            cwd=os.getcwd(), progress_bar=False, log_output=True, config=kernel_config(sockets),
        )
    except BaseException:
        recording.kill()
        recording.wait()
        if tmp.exists():
            os.replace(tmp, failed)
        raise
    finally:
        shutil.rmtree(sockets, ignore_errors=True)
    record = finish_provenance(recording)
    nb = nbformat.read(tmp, as_version=4)
    tidy(nb)
    nbformat.write(nb, tmp)
    html, _ = HTMLExporter().from_notebook_node(nb)
    html_tmp = out_dir / f".{target.stem}.tmp.html"
    html_tmp.write_text(html, encoding="utf-8")
    os.replace(html_tmp, target.with_suffix(".html"))
    prov = out_dir / "provenance" / f"{target.stem}.json"
    prov.parent.mkdir(parents=True, exist_ok=True)
    prov_tmp = prov.with_name(f".{prov.name}.tmp")
    prov_tmp.write_text(record)
    os.replace(prov_tmp, prov)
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
    from papermill.exceptions import PapermillExecutionError

    try:
        target = run(args.notebook, args.out_dir, params, args.suffix)
    except PapermillExecutionError as err:
        if err.ename in STOPS:  # a fault with a message that says it all: one line, not the cell's traceback
            print(f"{args.notebook}: {err.evalue}", file=sys.stderr)
            return 1
        raise
    print(f"running {args.notebook} -> {target}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
