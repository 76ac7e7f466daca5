"""The lock file: every package the tests exercise is pinned, and `make test` runs on exactly those versions."""

import os
import re
from importlib import metadata
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements-lock.txt"


def read_lock(path: Path) -> dict[str, str]:
    pins = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9._-]+)==([^\s;]+)", line)
        assert m, f"{path}:{n}: not an exact pin: {line!r}"
        pins[canonicalize_name(m.group(1))] = m.group(2)
    return pins


def required_closure(root: str, extras: set[str]) -> set[str]:
    """Every installed distribution that `root[extras]` needs, by the installed packages' own metadata."""
    seen: set[tuple[str, str]] = set()
    stack = [(root, extra) for extra in extras | {""}]
    while stack:
        name, extra = stack.pop()
        if (canonicalize_name(name), extra) in seen:
            continue
        seen.add((canonicalize_name(name), extra))
        try:
            reqs = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue
        env = dict(default_environment(), extra=extra)
        for req in map(Requirement, reqs):
            if req.marker is None or req.marker.evaluate(env):
                stack += [(req.name, e) for e in req.extras | {""}]
    return {name for name, _ in seen} - {canonicalize_name(root)}


def test_lock_pins_every_package_the_tests_need():
    pins = read_lock(LOCK)
    needed = required_closure("mtls", {"test"})
    assert {"numpy", "scikit-learn", "open3d", "numba", "laspy"} <= needed  # the walk saw the real tree
    missing = sorted(needed - set(pins))
    assert not missing, f"{LOCK.name} lacks {missing}: run `make lock`"


def nodeps_packages() -> set[str]:
    """The Makefile's NODEPS: installed after mtls[test] without their dependencies (ouster-sdk's pins conflict)."""
    line = next(ln for ln in (ROOT / "Makefile").read_text().splitlines() if ln.startswith("NODEPS"))
    return {canonicalize_name(Requirement(spec).name) for spec in re.findall(r'"([^"]+)"', line)}


def test_lock_pins_the_packages_installed_without_their_dependencies():
    nodeps = nodeps_packages()
    assert "ouster-sdk" in nodeps
    missing = sorted(nodeps - set(read_lock(LOCK)))
    assert not missing, f"{LOCK.name} lacks {missing} (the Makefile's NODEPS)"
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib

    extra = [Requirement(r) for r in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]["ouster"]]
    assert [r.name for r in extra] == ["ouster-sdk"] and extra[0].specifier.contains(read_lock(LOCK)["ouster-sdk"])


def test_pyproject_keeps_ranges_for_library_users():
    text = (ROOT / "pyproject.toml").read_text()
    assert "==" not in text.split("[project.scripts]")[0], "pyproject.toml pins a version; pins belong in the lock"


@pytest.mark.skipif(not os.environ.get("MTLS_LOCK"), reason="outside `make test` the environment is the user's")
def test_make_test_runs_on_the_locked_versions():
    lock = ROOT / os.environ["MTLS_LOCK"]
    pins = read_lock(lock)
    wrong = {}
    for name in required_closure("mtls", {"test"}) | nodeps_packages():
        have = metadata.version(name)
        if pins.get(name) != have:
            wrong[name] = (have, pins.get(name))
    assert not wrong, f"installed (have, locked) differ from {lock.name}: {wrong}"
