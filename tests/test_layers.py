"""The package's layers (../shared/docs/ARCHITECTURE.md, the README's layout): every import points down.

Bottom up: core -> io -> the stages georef, cluster, sizing (algorithms on in-memory types) ->
orchard (trees from the cloud, with the detector's DBSCAN) -> evaluate (it runs the detector for
Table 2 and the sweeps) -> sim -> calibrate -> report -> pipeline (where files meet algorithms) -> cli. A module may import its own package and
any lower layer, never a higher one or a sibling of its layer. Imports inside functions count.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "mtls"

CORE = ("errors", "enums", "cloud", "params", "time", "provenance", "describe", "__init__", "testing", "take", "rotation")
LAYERS = [CORE, ("io",), ("georef", "cluster", "sizing"), ("orchard",), ("evaluate",), ("sim",), ("calibrate",),
          ("report",), ("pipeline",), ("cli",)]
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
