"""Publish a finished run into `docs/results/<name>/`: its tables, figures, metrics, training histories and
every stage's provenance, each file checked against the run's dvc.lock, with a README naming per stage the
commit, the machine and the seconds it ran; and each trained CAE as a compact model folder (card, float16
last-epoch weights, test metrics) that `caevpr describe` takes as it is.

    caevpr publish RUN_DIR NAME [--to docs/results]

RUN_DIR is a checkout where `dvc repro` finished (its dvc.lock, params.yaml and reports/). Only what the
pipeline wrote is published: a file whose md5 is not the one its stage recorded in dvc.lock (edited by hand,
or left from another run) stops the publication with its name. Left out on purpose: Figure 1 and the rendered
notebooks (they show the dataset's images) and reports/eval (one row per query image). The folder is written
under a temporary name and replaces the old one only when complete.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import yaml

from ..run import machine
from ..run.atomic import atomic_dir, atomic_write, file_digest
from ..run.provenance import describe_commit, duration

# (pattern under reports/, folder in the publication, needed): the tables and figures stay at the top, flat,
# so that docs/results.md links them as results/<name>/<file>
PUBLISHED = (
    ("tables/*.md", ".", True), ("tables/*.csv", "tables", True),
    ("figures/fig[4-7]_*.png", ".", True), ("figures/train_*.png", ".", False),
    ("metrics/*.json", "metrics", True), ("train/*.csv", "train", False),
    ("provenance/*.json", "provenance", True),
)
MODELS = "data/models"
NEEDED_TABLES = ("table1_datasets", "table3_results", "comparisons", "claims", "paper_vs_run", "headline")


class PublishError(ValueError):
    """A run that cannot be published as it is: the message names the file and what to do."""


@dataclass(frozen=True)
class Stage:
    """One rendered stage notebook of the run and where it ran."""

    notebook: str
    commit: str
    machine: str
    seconds: float | None
    measures: str = ""  # what the seconds are: the work done, or a reuse of work done before


def what_ran(reports: Path, notebook: str, seconds: float | None, commit: str | None = None) -> str:
    """What a stage notebook's seconds measure: a training stage that took up a finished checkpoint only reloads it
    (its epochs' own seconds, from the per-epoch history, are given beside), a features stage that found complete
    stores only reopens them, an evaluation that took up methods' saved scores (recorded at a commit other than its
    own `commit`, in its metrics.json `computed`) scored only the others."""
    rendered = reports / f"{notebook}.ipynb"
    text = rendered.read_text() if rendered.is_file() else ""
    if notebook.startswith("03_train_"):
        history = reports / "train" / f"{notebook.removeprefix('03_train_')}.csv"
        if not history.is_file():
            return ""
        h = pd.read_csv(history)
        trained = float(h["seconds"].sum())
        epochs = int(h["epoch"].max())
        from ..store.checkpoints import resumed_after  # torch's import, only for the training stages

        before = resumed_after(text)
        if before is None and seconds is not None and seconds < 0.5 * trained:
            before = epochs  # no rendered notebook to say: a stage far shorter than its epochs only reloaded them
        if before is not None and before >= epochs:
            return f"reloaded a finished checkpoint; its {epochs} epochs took {trained:.0f} s in earlier pieces"
        if before:
            here = float(h.loc[h["epoch"] > before, "seconds"].sum())
            return (f"resumed after epoch {before}: epochs {before + 1}-{epochs} here, {here:.0f} s of training; "
                    f"all {epochs} took {trained:.0f} s")
        return f"{epochs} epochs, {trained:.0f} s of them training"
    if notebook == "02_features":
        reused = text.count("reusing complete store")
        return f"reopened {reused} complete stores made earlier" if reused else "computed the stores"
    metrics = reports / "eval" / notebook.removeprefix("05_evaluate_") / "metrics.json"
    if notebook.startswith("05_evaluate_") and commit and metrics.is_file():
        computed = json.loads(metrics.read_text()).get("computed", {})
        earlier = [c for c in computed.values() if c["commit"] != commit]
        if earlier:
            where = "; ".join(sorted({f"commit {c['commit']}, {c['machine']}" for c in earlier}))
            return (f"took up {len(earlier)} of {len(computed)} methods' scores computed earlier ({where}: "
                    f"{sum(c['seconds'] for c in earlier):.0f} s then); scored {len(computed) - len(earlier)} here")
    return "computed here"


def locked_outs(run: Path) -> dict[str, str]:
    """path -> md5 of every file output that dvc.lock records for the stages dvc.yaml defines now (dvc.lock
    keeps the entries of stages that were renamed or removed; those are not the run)."""
    lock_file = run / "dvc.lock"
    if not lock_file.is_file():
        raise PublishError(f"{lock_file} not found: publish a folder where `dvc repro` has run")
    from dvc.repo import Repo

    with Repo(str(run)) as repo:
        current = {s.name for s in repo.index.stages}
    lock = yaml.safe_load(lock_file.read_text())["stages"]
    return {o["path"]: o["md5"] for name, stage in lock.items() if name in current
            for o in stage.get("outs", []) if "md5" in o and not o["md5"].endswith(".dir")}


def locked_models(run: Path) -> dict[str, dict[str, str]]:
    """model folder (data/models/<config>) -> {file name: md5} of what its train stage recorded, read from the
    folder's DVC directory manifest in the run's cache, for the stages dvc.yaml defines now."""
    from dvc.repo import Repo

    with Repo(str(run)) as repo:
        current = {s.name for s in repo.index.stages}
    lock = yaml.safe_load((run / "dvc.lock").read_text())["stages"]
    out = {}
    for name, stage in lock.items():
        for o in stage.get("outs", []) if name in current else []:
            if not (o["path"].startswith(f"{MODELS}/") and o.get("md5", "").endswith(".dir")):
                continue
            manifest = run / ".dvc" / "cache" / "files" / "md5" / o["md5"][:2] / o["md5"][2:]
            if not manifest.is_file():
                raise PublishError(f"{manifest}: the file list of {o['path']} (stage {name}) is not in the run's DVC "
                                   f"cache, so its weights cannot be checked; run `dvc commit {name}` in {run}")
            out[o["path"]] = {e["relpath"]: e["md5"] for e in json.loads(manifest.read_text())}
    return out


def models(run: Path) -> list[Path]:
    """The run's trained model folders, each checked: its card and last-epoch weights as its stage wrote them."""
    from ..store.checkpoints import LAST
    from .modelcard import CARD

    found = []
    for folder, files in sorted(locked_models(run).items()):
        for f in (CARD, LAST):
            if f not in files:
                raise PublishError(f"{run / folder}: its train stage recorded no {f}; the model is not complete; "
                                   f"run `dvc repro` in {run}")
            if file_digest(run / folder / f, "md5") != files[f]:
                raise PublishError(f"{run / folder / f} differs from what its stage wrote (dvc.lock); run `dvc repro` in {run}")
        found.append(run / folder)
    return found


def publish_model(folder: Path, reports: Path, dst: Path) -> None:
    """A model folder `caevpr describe / match / info / export` take as it is: the card, the last-epoch
    weights in float16 and the run's test metrics of this model."""
    from ..store.checkpoints import LAST
    from .compact import COMPACT, TEST_METRICS, save_compact
    from .modelcard import CARD, read, test_metrics

    dst.mkdir(parents=True)
    shutil.copyfile(folder / CARD, dst / CARD)
    save_compact(folder / LAST, dst / COMPACT)
    with atomic_write(dst / TEST_METRICS) as t:
        t.write_text(json.dumps(test_metrics(read(folder), reports / "eval"), indent=1))


def stages(reports: Path) -> list[Stage]:
    """Every stage notebook's provenance, in pipeline order."""
    out, commits = [], []
    for f in sorted((reports / "provenance").glob("*.json")):
        prov = json.loads(f.read_text())
        commits.append(prov.get("commit"))
        rendered = reports / f"{f.stem}.ipynb"
        out.append(Stage(
            notebook=f.stem,
            commit=describe_commit(prov) if "commit" in prov else "not recorded (provenance before it named commits)",
            machine=machine.label(prov), seconds=duration(rendered) if rendered.is_file() else None))
    return [Stage(s.notebook, s.commit, s.machine, s.seconds, what_ran(reports, s.notebook, s.seconds, c))
            for s, c in zip(out, commits)]


def selected(run: Path) -> list[tuple[Path, str]]:
    """(source file, folder in the publication) of everything published, checked for the tables it needs."""
    reports = run / "reports"
    files = []
    for pattern, folder, needed in PUBLISHED:
        found = sorted(reports.glob(pattern))
        if needed and not found:
            raise PublishError(f"no {reports / pattern}: the run is not complete; run `dvc repro` in {run}")
        files += [(f, folder) for f in found]
    names = {f.stem for f, _ in files if f.suffix == ".md"}
    missing = [t for t in NEEDED_TABLES if t not in names]
    if missing:
        raise PublishError(f"{reports / 'tables'} lacks {', '.join(missing)} (.md): the report stage has not finished; "
                           f"run `dvc repro` in {run}")
    return files


def verify(run: Path, files: list[tuple[Path, str]]) -> None:
    """Every file that is a stage output must have the md5 its stage recorded in dvc.lock."""
    outs = locked_outs(run)
    for f, _ in files:
        rel = f.relative_to(run).as_posix()
        if rel not in outs:
            raise PublishError(f"{f} is not an output of any stage in {run / 'dvc.lock'}: left from another run? "
                               f"Delete it, or run `dvc repro` in {run}")
        if file_digest(f, "md5") != outs[rel]:
            raise PublishError(f"{f} differs from what its stage wrote (md5 in {run / 'dvc.lock'}): edited or stale; "
                               f"run `dvc repro` in {run} to remake it")


def readme(name: str, source: str, runs: list[Stage]) -> str:
    """The publication's README: where it came from, each stage's commit, machine and seconds, its files."""
    table = pd.DataFrame([{"stage notebook": s.notebook, "commit": s.commit, "machine": s.machine,
                           "seconds": "–" if s.seconds is None else f"{s.seconds:.0f}", "what the seconds measure": s.measures}
                          for s in runs])
    lines = [
        f"# {name}: a published run",
        "",
        f"Published by `caevpr publish {source} {name}` from that run's `reports/`: every file here is a",
        "stage output whose md5 equals the one in the run's `dvc.lock` (copied here with `params.yaml`). Each stage's",
        "provenance names the commit and machine of the stage's last run; a stage that resumed a checkpoint made",
        "earlier (the training) names where it finished, and the last column says what its seconds measure (a stage",
        "that reopened earlier work takes seconds; the earlier work's own time is given where it is recorded).",
        "Figure 1 and the rendered notebooks show the dataset's images and are not published.",
        "",
        table.to_markdown(index=False),
        "",
        f"Stage notebooks in all: {sum(s.seconds or 0 for s in runs):.0f} s.",
        "",
        "Here: the tables (Markdown; CSV in `tables/`), Figures 4-7 and the training curves, `metrics/` (what",
        "`dvc metrics show` reads), `train/` (per-epoch training histories), `provenance/` (one file per stage",
        "notebook), the run's `params.yaml` and `dvc.lock`, and `models/`: each trained CAE as a model folder that",
        "`caevpr describe`, `match`, `info` and `export` take as it is (its card `model.json`, the encoder's",
        "last-epoch weights rounded to float16 in `last.fp16.pt`, and its test metrics per pair in `test.json`).",
        "",
    ]
    return "\n".join(lines)


def publish(run: str | Path, name: str, to: str | Path = "docs/results") -> Path:
    """Copy the run's results into `to/name` (replacing it whole) after checking them; returns the folder."""
    source, run = str(run), Path(run).resolve()
    if not name or "/" in name or name.startswith("."):
        raise PublishError(f"publication name {name!r}: use a plain folder name such as 'nordland' or 'real_alexnet'")
    files = selected(run)
    verify(run, files)
    trained = models(run)
    runs = stages(run / "reports")
    target = Path(to) / name
    with atomic_dir(target) as tmp:
        for f, folder in files:
            (tmp / folder).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, tmp / folder / f.name)
        for folder in trained:
            publish_model(folder, run / "reports", tmp / "models" / folder.name)
        for extra in ("params.yaml", "dvc.lock"):
            shutil.copyfile(run / extra, tmp / extra)
        with atomic_write(tmp / "README.md") as t:
            t.write_text(readme(name, source, runs))
    return target


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="caevpr publish", description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a checkout where dvc repro has run")
    ap.add_argument("name", help="folder name under --to")
    ap.add_argument("--to", default="docs/results")
    args = ap.parse_args(argv)
    try:
        target = publish(args.run, args.name, args.to)
    except PublishError as e:
        print(f"caevpr publish: {e}", file=sys.stderr)
        return 2
    print(f"published {args.run} -> {target}")
    return 0
