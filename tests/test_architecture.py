"""The package's layering, read from its import statements (ast): the subpackages follow the data's way through
the pipeline, and a module imports only from its own subpackage or from one below it."""
from __future__ import annotations

import ast
import graphlib
import json
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "caevpr"
# lowest first; packages in one tuple are peers and do not import each other
LAYERS = (("run",), ("datasets", "retrieval"), ("models",), ("store", "config"), ("methods",), ("stages",), ("report", "release"),
          ("cli",))
RANK = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}
# the stages themselves: called by their notebooks (and tests), imported by no module of the package
STAGES = {"stages.features", "stages.train", "stages.baselines", "stages.evaluate"}


def module_name(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def imports(name: str) -> list[tuple[str, list[str], int]]:
    """(imported module, names taken from it, line) for every caevpr import of a module, relative or absolute,
    at the top or inside a function."""
    path = MODULES[name]
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                target = ".".join(base + (node.module.split(".") if node.module else []))
            elif (node.module or "").split(".")[0] == "caevpr":
                target = node.module[len("caevpr"):].lstrip(".")
            else:
                continue
            for a in node.names:  # `from ..models import pca`: the module models.pca itself
                sub = f"{target}.{a.name}" if target else a.name
                out.append((sub, [], node.lineno) if sub in MODULES else (target, [a.name], node.lineno))
        elif isinstance(node, ast.Import):
            out += [(a.name[len("caevpr."):], [], node.lineno) for a in node.names if a.name.startswith("caevpr.")]
    return out


def package_of(module: str) -> str:
    return module.split(".")[0]


def test_every_module_lives_in_a_layered_subpackage():
    loose = [m for m, path in MODULES.items() if path.parent == SRC and path.name not in ("__init__.py", "__main__.py")]
    assert not loose, f"modules outside the subpackages: {loose}"
    assert set(RANK) == {package_of(m) for m in MODULES if "." in m}


def test_every_subpackage_says_in_two_lines_what_lives_there():
    for pkg in RANK:
        doc = ast.get_docstring(ast.parse((SRC / pkg / "__init__.py").read_text()))
        assert doc and len(doc.splitlines()) <= 2, f"{pkg}/__init__.py: a docstring of at most two lines"


def test_imports_go_down_the_layers_never_up_or_sideways():
    wrong = []
    for m in MODULES:
        if "." not in m:
            continue
        for target, _, line in imports(m):
            a, b = package_of(m), package_of(target)
            if a != b and not RANK[b] < RANK[a]:
                wrong.append(f"{m}:{line} imports {target} ({b} is not below {a})")
    assert not wrong, "\n".join(wrong)


def test_stages_holds_the_stage_modules_only():
    """Issue 60: the configuration, the methods and what they share live in their own packages; stages/ is the stages."""
    assert {m for m in MODULES if m.startswith("stages.")} == STAGES


def test_no_module_imports_a_stage():
    wrong = [f"{m}:{line} imports the stage {t}" for m in MODULES for t, _, line in imports(m) if t in STAGES and t != m]
    assert not wrong, "\n".join(wrong)


def test_no_module_takes_a_private_name_of_another():
    wrong = []
    for m in MODULES:
        tree = ast.parse(MODULES[m].read_text())
        aliases = set()
        for target, names, line in imports(m):
            wrong += [f"{m}:{line} imports {target}.{n}" for n in names if n.startswith("_") and target != m]
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                aliases |= {a.asname or a.name for a in node.names if (node.level or (node.module or "").startswith("caevpr"))}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                    and node.attr.startswith("_") and not node.attr.startswith("__")):
                wrong.append(f"{m}:{node.lineno} uses {node.value.id}.{node.attr}")
    assert not wrong, "\n".join(wrong)


def import_graph() -> dict[str, set[str]]:
    """module -> the caevpr modules it imports, anywhere in its file (top level or inside a function)."""
    return {m: {t for t, _, _ in imports(m) if t in MODULES and t != m} for m in MODULES}


def test_no_import_circle():
    graph = import_graph()
    try:
        order = list(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as e:
        pytest.fail(f"import circle: {' -> '.join(e.args[1])}")
    # the method registry sits below the stages that use it; the search below the metrics computed from it
    assert order.index("methods.registry") < order.index("stages.baselines")
    assert order.index("methods.registry") < order.index("stages.evaluate")
    assert "retrieval.metrics" not in graph["retrieval.search"]


def notebook_imports(notebook: Path) -> set[str]:
    """The caevpr modules a stage notebook imports."""
    out = set()
    for cell in json.loads(notebook.read_text())["cells"]:
        if cell["cell_type"] != "code":
            continue
        for node in ast.walk(ast.parse("".join(cell["source"]))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "caevpr":
                base = node.module[len("caevpr."):]
                out |= {f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names}
    return out


DATA_FILES = {"report.tables": ["report/paper_table3.csv"]}  # files beside the code that a module reads


def code_deps(notebook: Path) -> list[str]:
    """What a stage running `notebook` depends on in src/: every module its imports reach, as files, or as the
    subpackage's folder where they reach all of its modules; and the data files those modules read."""
    graph, seen, todo = import_graph(), set(), list(notebook_imports(notebook))
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += graph[m]
    deps = []
    for pkg in RANK:
        members = {m for m in MODULES if m.startswith(pkg + ".")}
        used = members & seen
        if used == members:
            deps.append(f"src/caevpr/{pkg}")
        else:
            deps += [f"src/caevpr/{m.replace('.', '/')}.py" for m in sorted(used)]
            deps += [f"src/caevpr/{f}" for m in sorted(used) for f in DATA_FILES.get(m, [])]
    return deps


def test_every_data_file_of_the_package_is_named_with_the_module_that_reads_it():
    """DATA_FILES is kept by hand: a file added beside the code without an entry would not be a stage's dep."""
    found = {p.relative_to(SRC).as_posix() for p in SRC.rglob("*") if p.is_file() and p.suffix not in (".py", ".pyc")}
    listed = {f for files in DATA_FILES.values() for f in files}
    assert found == listed, f"data files in src/caevpr not in DATA_FILES (or listed and gone): {found ^ listed}"
    for module, files in DATA_FILES.items():
        assert all(Path(f).name in MODULES[module].read_text() for f in files), module


def stages() -> dict[str, dict]:
    """dvc.yaml's stages, a matrix or foreach stage by its `do` body."""
    return {name: s.get("do", s) for name, s in yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"].items()}


@pytest.mark.parametrize("stage", sorted(stages()))
def test_every_stage_depends_on_exactly_the_code_its_notebook_reaches(stage):
    """A change to a module a stage runs reruns it, and no other change does: its src/ deps are the import
    closure of its notebook (tests/test_architecture.py's `code_deps`)."""
    s = stages()[stage]
    notebook = ROOT / next(w for w in s["cmd"].split() if w.endswith(".ipynb"))
    assert f"notebooks/{notebook.name}" in s["deps"]
    listed = [d for d in s["deps"] if d.startswith("src/")]
    assert listed == code_deps(notebook), f"{stage}: deps should list {code_deps(notebook)} (python tests/test_architecture.py writes them)"


@pytest.mark.parametrize("bad", ["up", "private", "circle"])
def test_the_checks_catch_what_they_look_for(bad, tmp_path, monkeypatch):
    """Each rule fails on a package that breaks it (a copy of two modules, made to)."""
    root = tmp_path / "caevpr"
    for pkg in ("run", "models"):
        (root / pkg).mkdir(parents=True)
        (root / pkg / "__init__.py").write_text(f'"""{pkg}."""\n')
    low, high = root / "run" / "low.py", root / "models" / "high.py"
    low.write_text({"up": "from ..models.high import x\n", "private": "", "circle": "from ..models import high\n"}[bad])
    high.write_text({"up": "x = 1\n", "private": "from ..run.low import _y\n", "circle": "from ..run import low\n"}[bad])
    monkeypatch.setitem(globals(), "SRC", root)
    monkeypatch.setitem(globals(), "MODULES", {module_name(p): p for p in sorted(root.rglob("*.py"))})
    check = {"up": test_imports_go_down_the_layers_never_up_or_sideways, "private": test_no_module_takes_a_private_name_of_another,
             "circle": test_no_import_circle}[bad]
    with pytest.raises((AssertionError, pytest.fail.Exception)):
        check()


def test_a_circle_closed_inside_a_function_is_found(tmp_path, monkeypatch):
    """A circle closed by an import inside a function (as evaluate <-> baselines once was) is found."""
    root = tmp_path / "caevpr" / "models"
    root.mkdir(parents=True)
    (root / "__init__.py").write_text('"""models."""\n')
    (root / "a.py").write_text("from .b import f\n")
    (root / "b.py").write_text("def f():\n    from . import a\n")
    monkeypatch.setitem(globals(), "SRC", tmp_path / "caevpr")
    monkeypatch.setitem(globals(), "MODULES", {module_name(p): p for p in sorted((tmp_path / "caevpr").rglob("*.py"))})
    assert import_graph() == {"models": set(), "models.a": {"models.b"}, "models.b": {"models.a"}}
    with pytest.raises(pytest.fail.Exception, match="import circle"):
        test_no_import_circle()


def write_code_deps(dvc_yaml: Path = ROOT / "dvc.yaml") -> list[str]:
    """Rewrite each stage's src/ deps in dvc.yaml to its notebook's import closure (`code_deps`), in place, keeping
    every other line (comments, anchors); returns the stages whose deps changed."""
    import re

    lines, out, stage, changed = dvc_yaml.read_text().splitlines(keepends=True), [], None, []
    i = 0
    while i < len(lines):
        if m := re.match(r"^  ([a-z_]+):\s*$", lines[i]):
            stage = m.group(1)
        if re.match(r"^\s+- src/caevpr/", lines[i]):
            indent, old = lines[i][:lines[i].index("-")], []
            while i < len(lines) and re.match(r"^\s+- src/caevpr/", lines[i]):
                old.append(lines[i].split("#")[0].strip()[2:])
                i += 1
            notebook = ROOT / next(w for w in stages()[stage]["cmd"].split() if w.endswith(".ipynb"))
            new = code_deps(notebook)
            changed += [stage] if new != old else []
            out += [f"{indent}- {d}\n" for d in new]
            continue
        out.append(lines[i])
        i += 1
    dvc_yaml.write_text("".join(out))
    return changed


def test_the_deps_writer_restores_a_stages_closure(tmp_path):
    """`python tests/test_architecture.py` puts back a src dep removed by hand, and only there."""
    original = (ROOT / "dvc.yaml").read_text()
    edited = original.replace("      - src/caevpr/datasets/split.py\n", "", 1)
    assert edited != original
    (tmp_path / "dvc.yaml").write_text(edited)
    assert write_code_deps(tmp_path / "dvc.yaml") == ["split"]
    assert (tmp_path / "dvc.yaml").read_text() == original


if __name__ == "__main__":  # python tests/test_architecture.py: dvc.yaml's src deps made the import closure
    print("dvc.yaml: src deps rewritten for", ", ".join(write_code_deps()) or "no stage (already the closure)")
