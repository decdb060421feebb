"""Issue 60: a new descriptor method, or a new dataset reader, is one module and one registry line. A toy method is
added to a copy of the package that way, and the evaluation lists and scores it, the report labels and colours it and
`caevpr describe` offers it; a toy reader likewise is accepted by the configuration, read by the registry and checked
by `caevpr config`; with no other source file edited."""
from __future__ import annotations

import filecmp
import json
import os
import shutil
import subprocess
import sys

import pytest

from caevpr.methods import registry
from conftest import ROOT

TOY = '''\
"""`toy`: each channel's mean over the map, L2-normalised (a test's method: tests/test_registry.py)."""
from __future__ import annotations

import numpy as np

from ..models.backbones import output_shape
from ..retrieval.search import l2_normalise
from .method import Family, Method


class Toy(Family):
    kinds = {"toy": "channel means"}
    colours = {"toy": "gold"}
    options = {"toy": "each channel's mean"}

    def listed(self, P, backbone):
        c, _, _ = output_shape(backbone, P.features.height, P.features.width)
        return [Method("toy", backbone, c)]

    def map_fn(self, m, ctx):
        return lambda maps: l2_normalise(np.asarray(maps, np.float32).mean(axis=(2, 3)))


FAMILY = Toy()
'''

# run with the copy of the package first on sys.path: lists, scores, labels, colours and describes with the toy
PROBE = '''
import contextlib, io, json, sys
from pathlib import Path
sys.path.insert(0, {tests!r})
import caevpr
assert caevpr.__file__.startswith({copy!r}), caevpr.__file__
import cv2
import numpy as np
from caevpr.cli import commands
from caevpr.config import params
from caevpr.methods import registry
from caevpr.report import colours
from caevpr.stages import evaluate
from conftest import smooth_rgb, tiny_model
from test_train import _world

out, tmp = {{}}, Path({tmp!r})
available, _ = registry.listed(params.load({params!r}))
out["listed"] = [[m.kind, m.backbone, m.dim] for m in available if m.kind == "toy"]
split, stores = _world(tmp / "world")
pair = split.pair("day", "night", "test")
toy = registry.Method("toy", "synthetic", 8)
r = evaluate.evaluate_method(toy, registry.Context(stores={{"synthetic": stores}}), pair, (1, 5), keep=3, bins=20,
                             validation_pair=split.validation_pair("day", "night"))
def means(t):  # the toy's descriptors, made here by hand
    m = stores[t.name].read(stores[t.name].rows(t.images)).astype(np.float32).mean(axis=(2, 3))
    return m / np.linalg.norm(m, axis=1, keepdims=True)
top1 = (means(pair.query) @ means(pair.database).T).argmax(axis=1)
by_hand = float(np.mean([j in set(p.tolist()) for j, p in zip(top1, pair.positives)]))
out["scored"] = {{"R@1": r.recall[1], "by hand": by_hand, "queries": int(len(r.first_correct)),
                  "validation R@1": r.validation["R@1"]}}
out["label"], out["colour"] = toy.label, list(colours.family_colour("toy"))
help_text = io.StringIO()
with contextlib.redirect_stdout(help_text), contextlib.suppress(SystemExit):
    commands.main(["describe", "--help"])
out["help"] = help_text.getvalue()
(tmp / "img").mkdir()
for i in range(3):
    cv2.imwrite(str(tmp / "img" / f"{{i}}.png"), smooth_rgb(np.random.default_rng(i), 120, 160))
code = commands.main(["describe", "--model", str(tiny_model(tmp)), str(tmp / "img"), "--method", "toy",
                      "--out", str(tmp / "toy.npy")])
out["described"] = [code, list(np.load(tmp / "toy.npy").shape)]
print("RESULT" + json.dumps(out))
'''


def package_with(tmp_path, module: str, text: str, line: str):
    """A copy of the package with `module` (e.g. methods/toy.py) added and `line` put after the last registration line
    of its subpackage's registry.py; returns the copy, having checked that nothing else differs."""
    copy = tmp_path / "src" / "caevpr"
    shutil.copytree(ROOT / "src" / "caevpr", copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / module).write_text(text)
    registry_file = copy / module.split("/")[0] / "registry.py"
    lines = registry_file.read_text().splitlines(keepends=True)
    last = max(i for i, x in enumerate(lines) if x.startswith("from .") and x.rstrip().endswith("# noqa: F401"))
    lines.insert(last + 1, line + "\n")
    registry_file.write_text("".join(lines))

    def changed(d: filecmp.dircmp, at: str = "") -> list[str]:
        return [at + f for f in d.diff_files + d.left_only + d.right_only] + [
            x for name, sub in d.subdirs.items() for x in changed(sub, f"{at}{name}/")]

    assert sorted(changed(filecmp.dircmp(ROOT / "src" / "caevpr", copy, ignore=["__pycache__"]))) == sorted(
        [module, registry_file.relative_to(copy).as_posix()])
    return copy


def probe(tmp_path, script: str) -> dict:
    """What `script` prints after RESULT, run with the package's copy under `tmp_path` first on sys.path."""
    env = dict(os.environ, PYTHONPATH=f"{tmp_path / 'src'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    run = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.split("RESULT", 1)[1])


def test_a_toy_method_is_one_module_and_one_registry_line(tmp_path):
    copy = package_with(tmp_path, "methods/toy.py", TOY, "from .toy import FAMILY as toy  # noqa: F401")
    out = probe(tmp_path, PROBE.format(tests=str(ROOT / "tests"), copy=str(copy), tmp=str(tmp_path),
                                       params=str(ROOT / "params.yaml")))

    assert out["listed"] == [["toy", "efficientnet_lite0", 112]]  # listed for the default run's backbone, its C-d
    assert out["scored"]["queries"] == 8 and out["scored"]["R@1"] == pytest.approx(out["scored"]["by hand"])
    assert out["scored"]["R@1"] > 3 / 40  # above chance (three correct of 40 database images)
    assert 0 <= out["scored"]["validation R@1"] <= 1
    assert out["label"] == "synthetic channel means (8-d)"
    import matplotlib.colors as mcolors

    assert out["colour"] == pytest.approx(list(mcolors.to_rgb("gold")))
    assert "toy" in " ".join(out["help"].split())
    assert out["described"] == [0, [3, 112]]
    assert "toy" not in registry.kinds()  # the package itself is untouched


TOY_READER = '''\
"""`toy_folders`: each traversal a folder of images in natural order, image i at place i (a test's reader)."""
from __future__ import annotations

import numpy as np

from .images import list_images
from .reader import Reader, Reading
from .traversal import Traversal


class ToyFolders(Reader):
    kind = "toy_folders"

    def read(self, root, specs):
        travs = []
        for s in specs:
            files = list_images(root / (s.folder or s.name), "toy_folders")
            travs.append(Traversal(s.name, s.condition, tuple(map(str, files)), frames=np.arange(len(files))))
        return Reading(travs)


READER = ToyFolders()
'''

READER_PROBE = '''
import json, shutil, sys
from pathlib import Path
import caevpr
assert caevpr.__file__.startswith({copy!r}), caevpr.__file__
import yaml
from caevpr.config import command, params
from caevpr.datasets import registry

raw = yaml.safe_load(Path({params!r}).read_text())
raw["data"].update(kind="toy_folders", root={root!r})  # the default run's traversals, in folders of this layout
P = params.parse(raw)
ds = registry.open_dataset(P.data)
out = {{"kinds": list(registry.READERS), "read": {{t.name: [len(t), t.condition, int(t.frames[-1])] for t in ds.traversals}},
        "missing before": command.missing(P)}}
shutil.rmtree(Path({root!r}) / {gone!r})
out["missing after"] = command.missing(P)
print("RESULT" + json.dumps(out))
'''


def test_a_toy_reader_is_one_module_and_one_registry_line(tmp_path):
    import cv2
    import numpy as np

    copy = package_with(tmp_path, "datasets/toy_folders.py", TOY_READER,
                        "from .toy_folders import READER as toy_folders  # noqa: F401")
    import yaml

    root = tmp_path / "toy"
    traversals = yaml.safe_load((ROOT / "params.yaml").read_text())["data"]["traversals"]
    for n, t in enumerate(traversals, start=3):
        (root / t["name"]).mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(root / t["name"] / f"img{i}.png"), np.full((8, 8, 3), 40 * i, np.uint8))
    gone = traversals[-1]["name"]
    out = probe(tmp_path, READER_PROBE.format(copy=str(copy), params=str(ROOT / "params.yaml"), root=str(root), gone=gone))
    assert out["kinds"][-1] == "toy_folders"
    assert out["read"] == {t["name"]: [n, t["condition"], n - 1] for n, t in enumerate(traversals, start=3)}
    assert out["missing before"] == [] and out["missing after"] == [f"data (toy_folders): {root / gone} not found"]


def test_every_registered_kind_has_a_label_a_colour_and_one_family():
    seen = {}
    for family in registry.families():
        for kind in family.kinds:
            assert kind not in seen, f"{kind} in {type(family).__name__} and {seen[kind]}"
            seen[kind] = type(family).__name__
            assert family.colours.get(kind), kind
            assert set(family.swept + family.rivals + family.in_pr_figure) <= set(family.kinds), type(family).__name__
    assert registry.kinds("rivals") == ["pca", "pca_whiten", "pca_whiten_reg"]


def test_an_unknown_method_names_the_ones_there_are():
    class Card:
        backbone, config, dim = "efficientnet_lite0", "efficientnet_lite0_4-4-4_c1_s43", 64

    with pytest.raises(ValueError, match=r"--method 'pca-x': choose raw, gem, max, avg, pca-<dim>"):
        registry.option("pca-x", Card())
    assert registry.option("pca_whiten-256", Card()) == registry.Method("pca_whiten", "efficientnet_lite0", 256, config="256")
    with pytest.raises(ValueError, match="unknown method kind 'nope'"):
        registry.family_of("nope")


def test_touching_one_method_module_reruns_only_the_stages_that_import_it(tmp_path):
    """dvc status of a copy of the repository whose dvc.lock records the code as it is: after an edit of
    methods/pooling.py only the stages whose notebooks reach it (the baselines, each evaluation, the report) have
    changed deps; the demo, split, features and every training stage do not."""
    from dvc.repo import Repo

    from conftest import copy_repo

    repo_dir = copy_repo(tmp_path, lambda p: None)
    with Repo(str(repo_dir)) as repo:  # the lock of this code (the outputs, not made here, are missing alike)
        for stage in repo.index.stages:
            stage.save(allow_missing=True, run_cache=False)
            stage.dump(update_pipeline=False)

    def status() -> dict:
        run = subprocess.run([sys.executable, "-m", "dvc", "status", "--json"], cwd=repo_dir, capture_output=True,
                             text=True, check=True)
        return json.loads(run.stdout)

    before = status()
    module = repo_dir / "src/caevpr/methods/pooling.py"
    module.write_text(module.read_text() + "\n# touched\n")
    after = status()
    rerun = sorted(s for s in after if after[s] != before.get(s))
    evaluations = [f"evaluate@{i}" for i in range(len(yaml_pairs()))]
    assert rerun == ["baselines", *evaluations, "report"]


def yaml_pairs() -> list:
    import yaml

    return yaml.safe_load((ROOT / "params.yaml").read_text())["split"]["pairs"]
