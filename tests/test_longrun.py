"""caevpr longrun: a long run's checkpoints go into the repository and come back into a fresh worktree."""
import subprocess
from pathlib import Path

import pytest
import torch
import yaml

from caevpr.run import longrun

ROOT = Path(__file__).resolve().parents[1]


def state(epoch: int) -> dict:
    """A checkpoint as train.py writes it (its identity left out: only train.py reads that)."""
    history = [{"epoch": e, "train_loss": 1.0 / (e + 1), "val_loss": 1.0, "val_r1": 0.1 * e if e % 5 == 0 else float("nan"),
                "val_r5": float("nan"), "seconds": 10.0} for e in range(epoch + 1)]
    return {"epoch": epoch, "model": {"w": torch.full((3,), float(epoch))}, "history": history}


@pytest.fixture
def repo(tmp_path):
    """A git repository with a configuration and a long run of it, its checkpoint saved after epoch 5."""
    root = tmp_path / "repo"
    (root / "configs").mkdir(parents=True)
    (root / "configs" / "c.yaml").write_text("features:\n  fast: true  # a comment\n  batch_size: 16\ntrain:\n  fast: true\n")
    run = root / "runs" / "r"
    (run / "models" / "cae_s43").mkdir(parents=True)
    (run / "run.yaml").write_text("config: configs/c.yaml\nset:\n  features.fast: false\n  train.fast: false\n")
    torch.save(state(5), run / "models" / "cae_s43" / "state.pt")
    torch.save({"epoch": 5, "model": {}}, run / "models" / "cae_s43" / "best.pt")
    for cmd in (["init", "-q"], ["add", "."], ["-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "x"]):
        subprocess.run(["git", "-C", str(root), *cmd], check=True)
    return root, run


def test_start_restores_and_save_brings_back(repo):
    root, run = repo
    tree = longrun.start(run, root)
    assert tree == root / ".runs" / "r" and (tree / ".git").is_file()  # a git worktree
    assert yaml.safe_load((tree / "params.yaml").read_text()) == {"features": {"fast": False, "batch_size": 16},
                                                                   "train": {"fast": False}}
    here = tree / "data" / "models" / "cae_s43"
    assert torch.load(here / "state.pt", weights_only=True)["epoch"] == 5
    assert (here / "best.pt").read_bytes() == (run / "models" / "cae_s43" / "best.pt").read_bytes()

    torch.save(state(8), here / "state.pt")  # this session trained three more epochs
    (tree / "data" / "models" / "other_s44").mkdir()
    torch.save(state(2), tree / "data" / "models" / "other_s44" / "state.pt")
    progress = longrun.save(run, root)
    assert progress.set_index("config")["epoch"].to_dict() == {"cae_s43": 8, "other_s44": 2}
    assert progress.set_index("config")["val_r1"].to_dict()["cae_s43"] == pytest.approx(0.5)
    assert torch.load(run / "models" / "cae_s43" / "state.pt", weights_only=True)["epoch"] == 8
    pieces = longrun.read_pieces(run / "pieces.csv")
    assert pieces[["config", "from_epoch", "to_epoch", "seconds"]].values.tolist() == [
        ["cae_s43", 6, 8, 30.0], ["other_s44", 1, 2, 20.0]]
    assert pieces["commit"].str.len().min() >= 7 and pieces["machine"].str.contains("threads").all()

    assert len(longrun.read_pieces(run / "pieces.csv")) == len(longrun.save(run, root)) == 2  # nothing new: no new piece

    # commits of digits only survive a save as they were written (not as numbers)
    pieces.loc[0, "commit"], pieces.loc[1, "commit"] = "1234567", "12e4567"
    pieces.to_csv(run / "pieces.csv", index=False)
    torch.save(state(9), here / "state.pt")
    longrun.save(run, root)
    assert list(longrun.read_pieces(run / "pieces.csv")["commit"][:2]) == ["1234567", "12e4567"]
    assert (run / "pieces.csv").read_text().splitlines()[2].split(",")[5] == "12e4567"

    torch.save(state(3), here / "state.pt")  # an older checkpoint in the worktree is replaced by the saved one
    longrun.start(run, root)
    assert torch.load(here / "state.pt", weights_only=True)["epoch"] == 9


def test_start_takes_a_checkpoint_that_left_the_tree_from_gits_history(repo):
    """Issue 45: a published run's checkpoints leave the tree; a later piece of the run (new CAEs beside the
    finished ones) still starts from them, as the last commit that held them had them."""
    root, run = repo
    git = ["git", "-C", str(root), "-c", "user.name=t", "-c", "user.email=t@t"]
    (run / "pieces.csv").write_text("date,config,from_epoch,to_epoch,seconds,commit,machine\n"
                                    "2026-12-19,cae_s43,1,5,50.0,abc1234,a machine\n")
    kept = (run / "models" / "cae_s43" / "best.pt").read_bytes()
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "rm", "-rq", "runs/r/models"], check=True)
    subprocess.run([*git, "commit", "-qm", "the run is published: its checkpoints leave the tree"], check=True)
    assert not (run / "models").exists()
    here = longrun.start(run, root) / "data" / "models" / "cae_s43"
    assert torch.load(here / "state.pt", weights_only=True)["epoch"] == 5 and (here / "best.pt").read_bytes() == kept
    torch.save(state(9), here / "state.pt")  # the worktree's own, further on: a second start leaves it
    longrun.start(run, root)
    assert torch.load(here / "state.pt", weights_only=True)["epoch"] == 9
    torch.save(state(5), here / "state.pt")  # restored and not trained further: saving it is no new piece
    longrun.save(run, root)
    assert len(longrun.read_pieces(run / "pieces.csv")) == 1 and not (run / "models").exists()
    torch.save(state(7), here / "state.pt")  # trained on: a piece from the recorded epoch on
    longrun.save(run, root)
    assert longrun.read_pieces(run / "pieces.csv")[["from_epoch", "to_epoch"]].values.tolist() == [[1, 5], [6, 7]]
    (run / "pieces.csv").write_text((run / "pieces.csv").read_text() + "2026-12-20,never_saved_s43,1,2,5.0,abc1234,m\n")
    with pytest.raises(longrun.LongRunError, match="names never_saved_s43, but git's history holds no"):
        longrun.start(run, root)


def test_start_moves_worktree_to_head_and_keeps_its_lock(repo):
    root, run = repo
    tree = longrun.start(run, root)
    (tree / "dvc.lock").write_text("what dvc ran here\n")
    (root / "README.md").write_text("new\n")
    subprocess.run(["git", "-C", str(root), "add", "."], check=True)
    subprocess.run(["git", "-C", str(root), "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "y"], check=True)
    longrun.start(run, root)
    assert (tree / "README.md").read_text() == "new\n" and (tree / "dvc.lock").read_text() == "what dvc ran here\n"


def test_start_clears_the_default_runs_reports_but_not_its_own(repo):
    """The committed reports (the default run's) leave the worktree, so that `caevpr publish` sees only the
    run's outputs; what the run wrote there, committed path or not, survives a start at the same or a new HEAD."""
    root, run = repo
    (root / "reports" / "metrics").mkdir(parents=True)
    (root / "reports" / "train_default.json").write_text("default run\n")
    (root / "reports" / "metrics" / "eval.json").write_text("default run\n")
    subprocess.run(["git", "-C", str(root), "add", "."], check=True)
    subprocess.run(["git", "-C", str(root), "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "r"], check=True)
    tree = longrun.start(run, root)
    assert (tree / "README.md").exists() is False and (root / "reports" / "train_default.json").is_file()
    assert not (tree / "reports" / "train_default.json").exists() and not (tree / "reports" / "metrics" / "eval.json").exists()

    (tree / "reports" / "metrics" / "eval.json").write_text("this run\n")  # a committed path the run rewrote
    (tree / "reports" / "metrics" / "train_alex.json").write_text("this run\n")  # one the default run lacks
    longrun.start(run, root)  # same HEAD
    (root / "README.md").write_text("new\n")
    subprocess.run(["git", "-C", str(root), "add", "."], check=True)
    subprocess.run(["git", "-C", str(root), "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "y"], check=True)
    longrun.start(run, root)  # a new HEAD: checked out by force, the run's reports put back
    assert (tree / "README.md").read_text() == "new\n"
    assert sorted(str(f.relative_to(tree)) for f in (tree / "reports").rglob("*.json")) == [
        "reports/metrics/eval.json", "reports/metrics/train_alex.json"]
    assert {f.read_text() for f in (tree / "reports").rglob("*.json")} == {"this run\n"}


def test_bad_run_files_are_named(repo, capsys):
    root, run = repo
    (run / "run.yaml").write_text("config: configs/c.yaml\nset:\n  train.epochz: 3\n")
    with pytest.raises(longrun.LongRunError, match=r"run.yaml: set 'train.epochz': c.yaml has no key 'epochz'"):
        longrun.start(run, root)
    (run / "run.yaml").write_text("config: configs/missing.yaml\n")
    with pytest.raises(longrun.LongRunError, match="configs/missing.yaml"):
        longrun.start(run, root)
    assert longrun.main(["start", str(root / "runs" / "none")]) == 2
    assert "none/run.yaml not found" in capsys.readouterr().err
    with pytest.raises(longrun.LongRunError, match="longrun start"):
        longrun.save(run, root)  # no worktree yet


@pytest.mark.parametrize("run", sorted(p.parent.name for p in (ROOT / "runs").glob("*/run.yaml")))
def test_each_committed_long_run_makes_valid_params(run, tmp_path, monkeypatch):
    """runs/<name>/run.yaml over its configuration gives a params.yaml that params.load accepts, with the keys
    it sets (a key the configuration lacks, or a value params.py rejects, fails here rather than hours later)."""
    from caevpr.config import params

    spec = yaml.safe_load((ROOT / "runs" / run / "run.yaml").read_text())
    (tmp_path / "params.yaml").write_text(longrun.params_of(ROOT / "runs" / run, ROOT))
    monkeypatch.chdir(ROOT)  # the configurations' ../shared paths are relative to the repository
    P = params.load(tmp_path / "params.yaml")
    for key, value in spec["set"].items():
        section, name = key.split(".")
        assert getattr(getattr(P, section), name) == value, key


def test_save_and_start_carry_each_methods_saved_scores(repo):
    """The evaluation's pieces (store/scores.py) travel like checkpoints: `save` copies the worktree's new or
    changed ones to runs/<name>/scores/<pair>/, `start` puts the saved ones back where the worktree lacks them."""
    root, run = repo
    tree = longrun.start(run, root)
    pair = tree / "data" / "scores" / "summer__winter"
    pair.mkdir(parents=True)
    (pair / "raw_alexnet.npz").write_bytes(b"one")
    longrun.save(run, root)
    saved = run / "scores" / "summer__winter" / "raw_alexnet.npz"
    assert saved.read_bytes() == b"one"
    (pair / "raw_alexnet.npz").write_bytes(b"two")  # scored again (its identity changed): the new bytes are saved
    (pair / "gem_alexnet.npz").write_bytes(b"three")
    longrun.save(run, root)
    assert saved.read_bytes() == b"two" and (saved.parent / "gem_alexnet.npz").read_bytes() == b"three"
    (pair / "raw_alexnet.npz").unlink()  # a fresh worktree: the saved scores come back, the worktree's are kept
    (pair / "gem_alexnet.npz").write_bytes(b"four")
    longrun.start(run, root)
    assert (pair / "raw_alexnet.npz").read_bytes() == b"two"
    assert (pair / "gem_alexnet.npz").read_bytes() == b"four"
