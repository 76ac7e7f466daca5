"""The package's layers (../shared/docs/ARCHITECTURE.md, the README's layout): every import points down.

Bottom up: core -> io -> the stages georef, cluster, sizing (algorithms on in-memory types) ->
orchard (trees from the cloud, with the detector's DBSCAN) -> evaluate (it runs the detector for
Table 2 and the sweeps) -> sim -> calibrate -> report -> pipeline (where files meet algorithms) -> label (the
review-and-label web application, on the pipeline's inputs) -> cli ->
``python -m mtls`` (mtls/__main__.py).
A module may import its own package and any lower layer, never a higher one or a sibling of its layer.
Imports inside functions count.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "mtls"

CORE = ("errors", "enums", "cloud", "params", "time", "provenance", "describe", "__init__", "testing", "take",
        "rotation", "reflectance")
LAYERS = [CORE, ("io",), ("georef", "cluster", "sizing"), ("orchard",), ("evaluate",), ("sim",), ("calibrate",),
          ("report",), ("pipeline",), ("label",), ("cli",), ("__main__",)]
LEVEL = {name: k for k, names in enumerate(LAYERS) for name in names}


def _package(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _imports(path: Path) -> list[tuple[str, int]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "mtls":
            out.append((node.module, node.lineno))
            if node.module == "mtls":  # from mtls import io, ...
                out += [(f"mtls.{a.name}", node.lineno) for a in node.names if a.name in LEVEL]
        elif isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names if a.name.split(".")[0] == "mtls"]
    return out


MODULES = sorted(ROOT.rglob("*.py"))


def test_every_package_has_a_layer():
    packages = {p.relative_to(ROOT).parts[0].removesuffix(".py") for p in MODULES}
    assert packages <= set(LEVEL), packages - set(LEVEL)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_point_down(path):
    here = path.relative_to(ROOT).parts[0].removesuffix(".py")
    if here == "__init__":  # the public API re-exports lazily from every layer
        return
    bad = []
    for module, line in _imports(path):
        there = _package(module)
        if there == here or there == "__init__" and module == "mtls":
            continue
        if LEVEL[there] >= LEVEL[here] and not (LEVEL[here] == 0 and LEVEL[there] == 0):
            bad.append(f"line {line}: {module}")
    assert not bad, f"{path.relative_to(ROOT)} imports upward or sideways: {bad}"


def test_the_rules_of_the_orchard_scale_issue():
    """No module of cluster imports io or evaluate; none of io imports georef or cluster."""
    for pkg, banned in (("cluster", ("io", "evaluate")), ("io", ("georef", "cluster"))):
        for path in (ROOT / pkg).rglob("*.py"):
            hits = [m for m, _ in _imports(path) if _package(m) in banned]
            assert not hits, (path, hits)


# -- issue 23, item 5: stages read and write no files; no private name crosses modules; the report runs no stage --

STAGES = ("georef", "cluster", "sizing", "orchard", "evaluate")
#: calls that touch files: builtins, methods of paths and files, NumPy's and the file system's functions
FILE_CALLS = {"open", "read_text", "write_text", "read_bytes", "write_bytes", "glob", "rglob", "iterdir", "mkdir",
              "unlink", "rmdir", "is_file", "is_dir", "touch", "tofile", "load_toml"}
MODULE_CALLS = {"np": {"load", "save", "savez", "savez_compressed", "loadtxt", "savetxt", "genfromtxt", "fromfile",
                       "memmap"},
                "os": {"listdir", "remove", "makedirs", "rename", "replace", "scandir", "walk", "unlink"},
                "json": {"load", "dump"}, "pickle": {"load", "dump"}, "Image": {"open"}, "shutil": None}
FILE_MODULES = ("laspy", "PIL", "mtls.io.atomic", "mtls.io._files", "mtls.io.strict", "mtls.io.masks",
                "mtls.io.yieldmap", "mtls.io.image")


def _stage_modules():
    return [p for pkg in STAGES for p in sorted((ROOT / pkg).rglob("*.py"))]


def _file_use(path: Path) -> list[str]:
    """Where a module calls a file function or imports a reader, a writer or a file library."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id in FILE_CALLS:
                out.append(f"line {node.lineno}: {f.id}()")
            elif isinstance(f, ast.Attribute):
                owner = f.value.id if isinstance(f.value, ast.Name) else None
                banned = MODULE_CALLS.get(owner, ()) if owner in MODULE_CALLS else None
                if f.attr in FILE_CALLS or (owner in MODULE_CALLS and (banned is None or f.attr in banned)):
                    out.append(f"line {node.lineno}: {owner or '...'}.{f.attr}()")
        elif isinstance(node, ast.Import):
            out += [f"line {node.lineno}: import {a.name}" for a in node.names if a.name.startswith(FILE_MODULES)]
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.module.startswith(FILE_MODULES):
                out.append(f"line {node.lineno}: from {node.module} import ...")
            elif node.module.startswith("mtls."):
                out += [f"line {node.lineno}: from {node.module} import {a.name}" for a in node.names
                        if a.name in ("read", "write", "load_toml") or a.name.startswith(("read_", "write_", "load_"))]
    return out


@pytest.mark.parametrize("path", _stage_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_stages_read_and_write_no_files(path):
    """A stage (georef, cluster, sizing, orchard, evaluate) works on in-memory data: the readers and writers are
    mtls.io's, the pipeline layer calls them (ARCHITECTURE.md: "a stage reads no file")."""
    hits = _file_use(path)
    assert not hits, f"{path.relative_to(ROOT)} touches files: {hits}"


def test_the_file_rule_sees_what_it_bans(tmp_path):
    """The scanner itself: each kind of file access it bans is found in a module written to hold them all."""
    src = tmp_path / "m.py"
    src.write_text("import laspy\nfrom PIL import Image\nfrom mtls.io.las import read_las\nfrom mtls.io.atomic import "
                   "atomic_path\nopen('x')\np.read_text()\nnp.load('a')\nos.listdir('.')\nImage.open('a')\n"
                   "shutil.copy('a', 'b')\nnp.asarray([1])\np.name.split('.')\n")
    hits = _file_use(src)
    assert [h.split(":")[0] for h in hits] == [f"line {k}" for k in range(1, 11)], hits


def _private_imports(path: Path, root: Path = ROOT) -> list[str]:
    """Imports of a private name (``_x``, not a dunder) from another module, or of a private module (a ``_x``
    part) from outside the package that holds it."""
    here = ".".join(("mtls", *path.relative_to(root).with_suffix("").parts))
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "mtls":
            mods = [node.module]
            out += [f"line {node.lineno}: {node.module}.{a.name}" for a in node.names
                    if a.name.startswith("_") and not a.name.startswith("__") and node.module != here]
        elif isinstance(node, ast.Import):
            mods = [a.name for a in node.names if a.name.split(".")[0] == "mtls"]
        else:
            continue
        for m in mods:
            parts = m.split(".")
            for k, part in enumerate(parts):
                if part.startswith("_") and not part.startswith("__"):
                    owner = ".".join(parts[:k])  # the package holding the private module
                    if not here.startswith(owner + "."):
                        out.append(f"line {node.lineno}: {m}")
                    break
    return out


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_name_crosses_modules(path):
    hits = _private_imports(path)
    assert not hits, f"{path.relative_to(ROOT)} imports private names: {hits}"


def test_the_private_rule_sees_what_it_bans(tmp_path):
    (tmp_path / "mtls" / "pipeline").mkdir(parents=True)
    src = tmp_path / "mtls" / "pipeline" / "m.py"
    src.write_text("from mtls.io._files import atomic_path\nfrom mtls.cluster.knn import _kd_tree_mean\n"
                   "from mtls import __version__\nfrom mtls.io.atomic import atomic_path\nimport mtls.io._lzf\n")
    hits = _private_imports(src, tmp_path / "mtls")
    assert hits == ["line 1: mtls.io._files", "line 2: mtls.cluster.knn._kd_tree_mean", "line 5: mtls.io._lzf"], hits
    inside = tmp_path / "mtls" / "io" / "m.py"  # a private module of its own package is its package's business
    inside.parent.mkdir()
    inside.write_text("from mtls.io._files import check_readable\nfrom mtls.io.text import _is_number\n")
    assert _private_imports(inside, tmp_path / "mtls") == ["line 2: mtls.io.text._is_number"]


#: what the report may take from the stages: formatting, constants, and the two comparisons with the truth that no
#: command writes (the true fruit per detection of Fig. A1/A2, the sizes against truth_apples.csv)
REPORT_MAY_IMPORT = {("mtls.evaluate.sweep", "format_value"), ("mtls.evaluate.steps", "format_step_table"),
                     ("mtls.evaluate.reflectance", "DEFAULT_CLASS_NAMES"),
                     ("mtls.georef.fusion", "odometry_summary"), ("mtls.evaluate.iod", "overlap"),
                     ("mtls.sizing.metrics", "diameter_metrics")}


@pytest.mark.parametrize("path", sorted((ROOT / "report").rglob("*.py")), ids=lambda p: str(p.relative_to(ROOT)))
def test_the_report_runs_no_stage(path):
    """The report draws what the commands wrote (mtls orchard's trees, fruit and yield tables ...): it imports no
    stage algorithm (find_trees, yield_grid, detect, ...), only the few names above."""
    bad = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and _package(node.module) in LEVEL \
                and LEVEL[_package(node.module)] in range(LEVEL["georef"], LEVEL["report"]):
            bad += [f"line {node.lineno}: {node.module}.{a.name}" for a in node.names
                    if (node.module, a.name) not in REPORT_MAY_IMPORT]
        elif isinstance(node, ast.Import):
            bad += [f"line {node.lineno}: {a.name}" for a in node.names if a.name.split(".")[0] == "mtls"
                    and LEVEL.get(_package(a.name), 0) in range(LEVEL["georef"], LEVEL["report"])]
    assert not bad, f"{path.relative_to(ROOT)} imports stage code: {bad}"
