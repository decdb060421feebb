"""caevpr publish on the committed default run: what it copies, the README's provenance, and the runs it refuses."""
from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from caevpr.cli import commands
from caevpr.release import modelcard
from caevpr.release import describer as D
from caevpr.release.publish import PublishError, main, publish, what_ran
from conftest import smooth_rgb, tiny_model

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def run(tmp_path) -> Path:
    """A copy of the committed default run's pipeline files and reports/, and, for each model folder its train
    stages recorded, a tiny model standing in for it (the default run's weights are not committed): a card named
    as the run's model, its weights, and the DVC directory manifest that dvc.lock's hash points to."""
    run = tmp_path / "run"
    run.mkdir()
    for f in ("dvc.yaml", "dvc.lock", "params.yaml"):
        shutil.copyfile(ROOT / f, run / f)
    shutil.copytree(ROOT / ".dvc", run / ".dvc", ignore=shutil.ignore_patterns("cache", "tmp"))
    shutil.copytree(ROOT / "reports", run / "reports")
    subprocess.run(["git", "init", "-q"], cwd=run, check=True)
    from dvc.repo import Repo

    with Repo(str(run)) as repo:
        current = {s.name for s in repo.index.stages}
    lock = yaml.safe_load((run / "dvc.lock").read_text())["stages"]
    for stage in (s for name, s in lock.items() if name.startswith("train") and name in current):
        out = next(o for o in stage["outs"] if o["path"].startswith("data/models/"))
        folder = run / out["path"]
        (tmp_path / "tiny" / folder.name).mkdir(parents=True)
        tiny = tiny_model(tmp_path / "tiny" / folder.name)
        folder.mkdir(parents=True)
        card = modelcard.read(tiny)
        modelcard.write(folder, replace(card, config=folder.name))
        shutil.copyfile(tiny / "last.pt", folder / "last.pt")
        manifest = run / ".dvc/cache/files/md5" / out["md5"][:2] / out["md5"][2:]
        manifest.parent.mkdir(parents=True, exist_ok=True)
        manifest.write_text(json.dumps([{"md5": hashlib.md5((folder / f).read_bytes()).hexdigest(), "relpath": f}
                                        for f in ("last.pt", "model.json")]))
    return run


def test_publishes_the_tables_figures_metrics_and_provenance_as_the_run_wrote_them(run, tmp_path):
    out = publish(run, "default", tmp_path / "results")
    for name in ("table1_datasets.md", "table3_results.md", "claims.md", "comparisons.md", "paper_vs_run.md",
                 "fig5_ap_vs_dimension.png", "fig7_precision_recall.png", "tables/table3_results.csv",
                 "metrics/eval_night__snow.json", "provenance/04_baselines.json", "params.yaml", "dvc.lock"):
        assert (out / name).is_file(), name
    copied = [f for f in out.rglob("*") if f.is_file() and f.name != "README.md" and "models" not in f.parts]
    for f in copied:
        rel = f.relative_to(out)
        source = next(p for p in (run / rel, *(run / "reports").rglob(rel.name)) if p.is_file())
        assert f.read_bytes() == source.read_bytes(), rel
    # images of the dataset and per-query results stay out
    assert not list(out.rglob("fig1_*")) and not list(out.rglob("*.ipynb")) and not list(out.rglob("*.html"))
    assert not list(out.rglob("retrievals.csv"))
    readme = (out / "README.md").read_text()
    provenance = sorted((run / "reports/provenance").glob("*.json"))
    for p in provenance:
        row = next(line for line in readme.splitlines() if line.startswith(f"| {p.stem} "))
        assert json.loads(p.read_text())["cpu"] in row
        seconds = json.loads((run / "reports" / f"{p.stem}.ipynb").read_text())["metadata"]["papermill"]["duration"]
        cells = [c.strip() for c in row.strip(" |").split("|")]
        assert cells[3] == f"{seconds:.0f}", row
        if p.stem.startswith("03_train_"):  # what the seconds measure: the epochs trained, from the history
            epochs = int(yaml.safe_load((run / "params.yaml").read_text())["train"]["epochs"])
            assert cells[4].startswith((f"{epochs} epochs, ", f"reloaded a finished checkpoint; its {epochs} epochs",
                                        "resumed after epoch ")), row
        elif p.stem == "02_features":
            assert cells[4] in ("computed the stores",) or cells[4].startswith("reopened "), row


def test_a_stage_whose_provenance_names_its_commit_shows_it(run, tmp_path):
    p = run / "reports/provenance/06_report.json"
    prov = json.loads(p.read_text())
    prov.update({"commit": "abc1234", "date": "2026-12-18", "local changes": ["params.yaml"]})
    p.write_text(json.dumps(prov, indent=1))
    # the provenance file is a stage output: record its new md5 as `dvc commit` would
    lock = yaml.safe_load((run / "dvc.lock").read_text())
    out = next(o for o in lock["stages"]["report"]["outs"] if o["path"] == "reports/provenance/06_report.json")
    out["md5"] = hashlib.md5(p.read_bytes()).hexdigest()
    (run / "dvc.lock").write_text(yaml.safe_dump(lock))
    readme = (publish(run, "default", tmp_path / "results") / "README.md").read_text()
    assert "commit abc1234 (2026-12-18) + local changes to params.yaml" in readme


def test_an_evaluation_that_took_up_saved_scores_says_how_many_from_where_and_their_seconds_then(tmp_path):
    """A method's scores taken up from an earlier run's piece carry that run's commit (metrics.json `computed`): the
    README must not call the stage's seconds the scoring's, nor the scores computed here."""
    pair = tmp_path / "eval" / "summer__winter"
    pair.mkdir(parents=True)
    then = {"machine": "AMD EPYC, AVX2, 2 threads", "date": "2026-12-20", "commit": "abc1234"}
    computed = {"raw a": {**then, "seconds": 40.0}, "pca a 64": {**then, "seconds": 12.5},
                "cae a 8-8-8_c1_s43": {**then, "commit": "def5678", "seconds": 3.0}}
    (pair / "metrics.json").write_text(json.dumps({"computed": computed}))
    said = what_ran(tmp_path, "05_evaluate_summer__winter", 4.0, "def5678")
    assert said == "took up 2 of 3 methods' scores computed earlier (commit abc1234, AMD EPYC, AVX2, 2 threads: 52 s then); scored 1 here"
    assert what_ran(tmp_path, "05_evaluate_summer__winter", 4.0, "abc1234").startswith("took up 1 of 3 ")
    computed["cae a 8-8-8_c1_s43"]["commit"] = "abc1234"
    (pair / "metrics.json").write_text(json.dumps({"computed": computed}))
    assert what_ran(tmp_path, "05_evaluate_summer__winter", 60.0, "abc1234") == "computed here"


def test_the_compact_weights_keep_the_encoder_alone_and_describe_as_the_full_checkpoint(tmp_path):
    """A published last.fp16.pt holds the encoder only (the descriptor needs nothing else): its CAE gives the
    full checkpoint's codes and says, when asked to reconstruct, that it has no decoder."""
    import torch

    from caevpr.release import compact
    from caevpr.store import checkpoints

    folder = tiny_model(tmp_path)
    compact.save_compact(folder / checkpoints.LAST, tmp_path / compact.COMPACT)
    saved = torch.load(tmp_path / compact.COMPACT, weights_only=True)["model"]
    assert saved and not [k for k in saved if not k.startswith("encoder.")]
    full = checkpoints.load_model(folder / checkpoints.LAST, (112, 16, 12))
    small = checkpoints.load_model(tmp_path / compact.COMPACT, (112, 16, 12)).float()
    maps = torch.randn(3, 112, 16, 12)
    assert torch.nn.functional.cosine_similarity(full.describe(maps), small.describe(maps)).min() >= 0.9999
    with pytest.raises(ValueError, match="encoder-only weights .* cannot reconstruct"):
        small(maps)


def test_a_training_stage_says_whether_it_trained_resumed_or_only_reloaded(tmp_path):
    """The README's seconds of a training stage: all its epochs, the epochs after the checkpoint it resumed (as the
    rendered notebook says), or only a reload of a finished checkpoint."""
    (tmp_path / "train").mkdir()
    (tmp_path / "train" / "a_s43.csv").write_text("epoch,seconds\n0,0\n1,100\n2,110\n3,120\n4,130\n")
    notebook = tmp_path / "03_train_a_s43.ipynb"
    assert what_ran(tmp_path, "03_train_a_s43", 470.0) == "4 epochs, 460 s of them training"
    from caevpr.store.checkpoints import RESUMING

    logged = lambda epoch: json.dumps({"text": [RESUMING.format(name="a_s43", epoch=epoch, epochs=4) + "\n"]})  # noqa: E731
    notebook.write_text(logged(2))
    assert what_ran(tmp_path, "03_train_a_s43", 260.0) == ("resumed after epoch 2: epochs 3-4 here, 250 s of training; "
                                                           "all 4 took 460 s")
    notebook.write_text(logged(4))
    assert what_ran(tmp_path, "03_train_a_s43", 9.0) == "reloaded a finished checkpoint; its 4 epochs took 460 s in earlier pieces"
    notebook.unlink()  # no rendered notebook: a stage far shorter than its epochs only reloaded them
    assert what_ran(tmp_path, "03_train_a_s43", 9.0).startswith("reloaded a finished checkpoint")


def test_a_file_edited_after_the_run_is_refused_and_the_old_publication_kept(run, tmp_path):
    out = publish(run, "default", tmp_path / "results")
    table = run / "reports/tables/table3_results.md"
    table.write_text(table.read_text().replace("0.", "0.9", 1))
    with pytest.raises(PublishError, match="table3_results.md differs from what its stage wrote"):
        publish(run, "default", tmp_path / "results")
    assert (out / "table3_results.md").read_bytes() == (ROOT / "reports/tables/table3_results.md").read_bytes()
    assert not list((tmp_path / "results").glob(".default.tmp*"))


def test_a_file_no_stage_wrote_is_refused(run, tmp_path):
    shutil.copyfile(run / "reports/figures/fig5_ap_vs_dimension.png", run / "reports/figures/fig5_old.png")
    with pytest.raises(PublishError, match="fig5_old.png is not an output of any stage"):
        publish(run, "default", tmp_path / "results")


def test_an_unfinished_run_is_refused_with_what_to_do(run, tmp_path, capsys):
    (run / "reports/tables/claims.md").unlink()
    assert main([str(run), "default", "--to", str(tmp_path / "results")]) == 2
    err = capsys.readouterr().err
    assert "lacks claims" in err and "dvc repro" in err
    assert not (tmp_path / "results/default").exists()
    with pytest.raises(PublishError, match="plain folder name"):
        publish(run, "../elsewhere", tmp_path / "results")


def test_republishing_replaces_the_whole_folder(run, tmp_path):
    out = publish(run, "default", tmp_path / "results")
    (out / "stale.md").write_text("left from an older publication")
    publish(run, "default", tmp_path / "results")
    assert not (out / "stale.md").exists() and (out / "README.md").is_file()


def test_each_model_is_published_as_a_folder_that_caevpr_takes_as_it_is(run, tmp_path, capsys):
    out = publish(run, "default", tmp_path / "results")
    trained = sorted(p.parent for p in (run / "data/models").glob("*/model.json"))
    assert sorted(p.name for p in (out / "models").iterdir()) == [p.name for p in trained] and trained
    rng = np.random.default_rng(0)
    images = []
    for i in range(3):
        images.append(tmp_path / f"img{i}.png")
        cv2.imwrite(str(images[-1]), smooth_rgb(rng, 120, 160))
    for source in trained:
        published = out / "models" / source.name
        assert sorted(f.name for f in published.iterdir()) == ["last.fp16.pt", "model.json", "test.json"]
        assert (published / "model.json").read_bytes() == (source / "model.json").read_bytes()
        assert (published / "last.fp16.pt").stat().st_size < 0.75 * (source / "last.pt").stat().st_size
        # the float16 weights give the descriptors of the float32 ones
        a = D.Describer(source).describe(images, tmp_path / f".a-{source.name}")
        b = D.Describer(published).describe(images, tmp_path / f".b-{source.name}")
        assert (a * b).sum(1).min() >= 0.9999
        # caevpr info shows the run's test metrics of this model, from the folder alone
        capsys.readouterr()  # the describe bars above (on stdout where a kernel's modules are loaded, as after test_pipeline)
        assert commands.main(["info", "--model", str(published), "--eval", str(tmp_path / "nowhere")]) == 0
        shown = json.loads(capsys.readouterr().out)
        saved = json.loads((run / "reports/eval/night__snow/metrics.json").read_text())["methods"][modelcard.read(source).method]
        assert shown["test"]["dbNight vs. qSnow"]["R@1"] == round(saved["R@1"], 4)


def test_a_model_whose_weights_changed_after_its_stage_is_refused(run, tmp_path):
    last = next((run / "data/models").glob("*/last.pt"))
    last.write_bytes(last.read_bytes() + b"\0")
    with pytest.raises(PublishError, match="last.pt differs from what its stage wrote"):
        publish(run, "default", tmp_path / "results")
