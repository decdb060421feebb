"""The house: notebooks committed clean, and docs whose links resolve (the imports: test_architecture.py)."""
import importlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_stage_notebooks_are_committed_clean_and_start_at_the_repository_root(path):
    nb = json.loads(path.read_text())
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert all(not c["outputs"] and c.get("execution_count") is None for c in code), "commit notebooks without outputs"
    ids = [c.get("id") for c in nb["cells"]]  # nbformat 4.5: every cell has a unique id (else a warning per run)
    assert all(ids) and len(set(ids)) == len(ids), "every cell needs a unique id"
    assert nb["metadata"]["kernelspec"]["name"] == "caevpr"
    assert "parameters" in code[0]["metadata"].get("tags", [])
    first = "".join(code[1]["source"])
    assert first.startswith("from caevpr.run import notebook\nnotebook.setup()"), "the first cell after the parameters"


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
PATH = re.compile(r"(?<![\w./-])((?:bench|src|tests|notebooks|configs|environment|docs)/[\w./-]*[\w/])")


def _named_paths(text: str):
    """Markdown link targets (relative ones, with their #anchor if any) and repository paths named in the text."""
    for m in LINK.finditer(text):
        target = m.group(1)
        if not re.match(r"[a-z]+:", target) and not target.startswith("#"):
            yield "link", target
    for m in PATH.finditer(text):
        path = m.group(1)
        if not re.search(r"[<>{}*]", text[m.end():m.end() + 1] + path):
            yield "path", path


def anchors(md: Path) -> set[str]:
    """The #anchors GitHub gives a Markdown file's headings."""
    heads = re.findall(r"^#+ (.+)$", md.read_text(), flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in heads}


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_link_and_named_path_of_the_docs_exists(doc):
    missing = []
    for kind, target in _named_paths(doc.read_text()):
        target, _, anchor = target.partition("#")
        base = doc.parent if kind == "link" else ROOT
        if not (base / target).exists():
            missing.append(f"{kind} {target}")
        elif anchor and target.endswith(".md") and anchor not in anchors(base / target):
            missing.append(f"anchor {target}#{anchor}")
    assert not missing, f"{doc.relative_to(ROOT)} names what does not exist: {missing}"


IMPORT = re.compile(r"^\s*from (caevpr[\w.]*) import ([\w, ]+)$|`(caevpr\.[\w.]+)`", re.M)


def _named_objects(text: str):
    """The package's objects a text names: `from caevpr.x import a, b` in its code and `caevpr.x.y` in backticks."""
    for m in IMPORT.finditer(text):
        if m.group(3):
            yield m.group(3)
        else:
            yield from (f"{m.group(1)}.{name.strip()}" for name in m.group(2).split(","))


def _resolves(dotted: str) -> bool:
    """Whether `dotted` is a module of the package or a name in one (the longest importable prefix, then getattr)."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        module = ".".join(parts[:cut])
        try:
            obj = importlib.import_module(module)
        except ModuleNotFoundError as err:
            if not (err.name and f"{module}.".startswith(f"{err.name}.")):
                raise  # the module is there but needs something missing: say that, not "the docs are wrong"
            continue
        try:
            for name in parts[cut:]:
                obj = getattr(obj, name)
        except AttributeError:
            return False
        return True
    return False


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_module_and_function_the_docs_name_exists(doc):
    """A doc's code must run as written: a module moved into a subpackage leaves its old import behind otherwise."""
    missing = [name for name in _named_objects(doc.read_text()) if not _resolves(name)]
    assert not missing, f"{doc.relative_to(ROOT)} names what the package does not have: {missing}"


def _markdown(notebook: Path) -> str:
    return "\n\n".join("".join(c["source"]) for c in json.loads(notebook.read_text())["cells"] if c["cell_type"] == "markdown")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_every_path_and_module_a_stage_notebook_names_exists(path):
    """The notebooks' own text points readers at the code (it named src/caevpr/cae.py long after it moved)."""
    text = _markdown(path)
    missing = [f"{kind} {target}" for kind, target in _named_paths(text)
               if not ((path.parent if kind == "link" else ROOT) / target.partition("#")[0]).exists()]
    missing += [name for name in _named_objects(text) if not _resolves(name)]
    assert not missing, f"{path.relative_to(ROOT)} names what does not exist: {missing}"


def test_the_import_check_catches_a_moved_module():
    text = "```python\nfrom caevpr.export import prepare\nfrom caevpr.release.onnx import prepare, nothing\n```\n" \
           "and `caevpr.release.modelcard.read`"
    found = list(_named_objects(text))
    assert found == ["caevpr.export.prepare", "caevpr.release.onnx.prepare", "caevpr.release.onnx.nothing",
                     "caevpr.release.modelcard.read"]
    assert [_resolves(n) for n in found] == [False, True, False, True]


def test_the_link_check_catches_a_broken_link_and_a_missing_script():
    text = "see [the docs](docs/nowhere.md), `bench/nothing.py` and [ok](https://example.org) `src/caevpr/models/cae.py`"
    found = list(_named_paths(text))
    assert anchors(ROOT / "docs/benchmarks.md") >= {"memory", "retrieval-with-fast-path-maps", "the-papers-configuration-in-miniature"}
    assert ("link", "docs/nowhere.md") in found and ("path", "bench/nothing.py") in found
    assert ("path", "src/caevpr/models/cae.py") in found and not any("example.org" in t for _, t in found)
    assert not (ROOT / "bench/nothing.py").exists() and (ROOT / "src/caevpr/models/cae.py").exists()


def test_the_readme_is_a_front_door():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 170  # 160 before the headline table of the published run (16 lines, 25 since
    # issue 44's pairs) came in
    for command in ("bash environment/setup.sh && . .venv/bin/activate && dvc repro",
                    "bash environment/setup.sh && . .venv/bin/activate && python -m pytest"):
        assert command in readme
    linked = {t for k, t in _named_paths(readme) if k == "link"}
    for page in ("datasets.md", "method.md", "evaluation.md", "results.md", "use.md", "benchmarks.md", "scaling.md",
                 "reliability.md"):
        assert f"docs/{page}" in linked, page
        first = (ROOT / "docs" / page).read_text().split("\n\n")[1]
        assert first.strip(), f"docs/{page} starts with what it answers"


def test_setup_refuses_a_disk_without_room_for_the_environment_and_names_the_folder(tmp_path):
    """A fresh install needs ~7.3 GB at pip's peak; on a disk without it setup.sh stops before pip starts, with one
    line naming the folder, what it has and what it needs, and makes no .venv."""
    (tmp_path / "environment").mkdir()
    for name in ("environment/setup.sh", "environment/requirements.txt", "pyproject.toml"):
        shutil.copy(ROOT / name, tmp_path / name)
    run = subprocess.run(["bash", "environment/setup.sh"], cwd=tmp_path, capture_output=True, text=True,
                         env={"PATH": "/usr/bin:/bin", "CAEVPR_SETUP_NEED_MB": "1000000000"}, timeout=60)
    assert run.returncode == 1, run.stdout + run.stderr
    assert f"{tmp_path} has " in run.stderr and "MB free" in run.stderr and "needs about 1000000000 MB" in run.stderr
    assert not (tmp_path / ".venv").exists()


def test_the_suite_refuses_a_disk_without_room_for_its_peak_and_names_the_folder(tmp_path):
    """conftest.pytest_sessionstart: a disk without room for the miniatures stops the suite before any test, in one
    line naming the folder, what it has and what it needs (not a stage's write error minutes in)."""
    run = subprocess.run([sys.executable, "-m", "pytest", "-n", "2", f"--basetemp={tmp_path / 'base'}",
                          "tests/test_layout.py::test_the_readme_is_a_front_door"], cwd=ROOT, capture_output=True,
                         text=True, env={**os.environ, "CAEVPR_TEST_NEED_MB": "1000000000"}, timeout=120)
    assert run.returncode == 1, run.stdout + run.stderr
    out = run.stdout + run.stderr
    assert f"{tmp_path / 'base'} has " in out and "MB free" in out and "needs about 1000000000 MB" in out, out
    assert "passed" not in out.splitlines()[-1]


def test_the_table_3_shown_in_docs_results_is_the_published_run_file():
    """docs/results.md shows each published run's Table 3 inline; it must be docs/results/<name>/table3_results.md
    as the run wrote it, not a copy edited by hand or left behind when the run was republished."""
    shown = (ROOT / "docs/results.md").read_text()
    published = sorted((ROOT / "docs/results").glob("*/table3_results.md"))
    assert published
    for table in published:
        assert table.read_text().strip() in shown, table


def test_the_causes_shown_in_docs_results_are_the_published_runs_differences_table():
    """docs/results.md's "Why the numbers differ from the paper" shows each published run's measured causes
    (docs/results/<name>/differences.md, when its report measured any) as the run wrote them."""
    shown = (ROOT / "docs/results.md").read_text()
    assert "## Why the numbers differ from the paper" in shown
    measured = [t for t in sorted((ROOT / "docs/results").glob("*/differences.md"))
                if len(t.read_text().strip().splitlines()) > 4]  # a caption, a blank line, the header, its rule: no cause
    assert measured, "no published run measured a cause of its differences from the paper (report.differences)"
    for table in measured:
        assert table.read_text().strip() in shown, table


def test_the_readme_headline_is_a_published_runs_headline_table():
    """The README's headline is docs/results/<name>/headline.md of a published run (its report stage's summary
    table: R@1 and AP with intervals, the paper's values beside them), shown as the run wrote it."""
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"<!-- headline: (docs/results/[\w.-]+/headline\.md) -->\n(.*?)\n<!-- /headline -->", readme, re.S)
    assert blocks, "README.md: no <!-- headline: docs/results/<name>/headline.md --> ... <!-- /headline --> block"
    for path, shown in blocks:
        assert shown.strip() == (ROOT / path).read_text().strip(), f"README.md's headline is not {path} as published"


PACKAGE_PATH = re.compile(r"(?<![\w./-])((?:run|datasets|retrieval|models|store|config|methods|stages|report|release|cli)"
                          r"/[\w/-]*\w\.(?:py|csv))")
COMMENTED = [ROOT / "params.yaml", ROOT / "dvc.yaml", *sorted((ROOT / "configs").glob("*.yaml")),
             *sorted((ROOT / "src").rglob("*.py"))]


@pytest.mark.parametrize("source", COMMENTED, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_path_a_comment_or_docstring_names_exists(source):
    """Issue 60: the repository paths (src/..., tests/..., configs/...) a source file, params.yaml, dvc.yaml or a
    configuration names, and in the package the paths it names within it (stages/evaluate.py), exist."""
    text = source.read_text()
    named = [p for kind, p in _named_paths(text) if kind == "path"]
    missing = [p for p in named if not (ROOT / p).exists()]
    missing += [p for p in PACKAGE_PATH.findall(text) if not (ROOT / "src/caevpr" / p).exists()]
    assert not missing, f"{source.relative_to(ROOT)} names paths that do not exist: {missing}"
