"""The package layout: namespaced import names, layers that only point down, no import cycles.

The folders ``drivers/``, ``calib/`` and ``safety/`` install as ``hopper_rt.drivers``,
``hopper_rt.calib`` and ``hopper_rt.safety`` (setuptools ``package-dir``), which import-linter's
file-system scan cannot follow; this test reads every module's imports with :mod:`ast` instead,
function-local imports included.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

LAYERS = [
    ["hopper_rt.app"],
    ["hopper_rt.calib"],
    ["hopper_rt.studies", "hopper_rt.bringup"],
    ["hopper_rt.runtime"],
    ["hopper_rt.drivers"],
    ["hopper_rt.logs"],
    ["hopper_rt.robots"],
    ["hopper_rt.control", "hopper_rt.safety"],
    ["hopper_rt.core"],
]
"""Top to bottom. A module may import from its own package and from any layer below; packages
that share a layer are independent of each other."""


def _package_dirs() -> dict[str, Path]:
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    return {name: ROOT / folder for name, folder in conf["package-dir"].items()}


def _modules() -> dict[str, Path]:
    mods: dict[str, Path] = {}
    dirs = _package_dirs()
    for pkg, folder in dirs.items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("").parts
            name = ".".join((pkg, *rel))
            if any(name.startswith(other + ".") or name == other for other in dirs
                   if other != pkg and other.startswith(pkg + ".")):
                continue
            mods[name.removesuffix(".__init__")] = path
    return mods


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = base[: len(base) - (node.level - 1)]
                mod = ".".join(stem + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        for t in targets:
            while t and t not in modules:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def _layer(name: str) -> tuple[int, str] | None:
    for i, group in enumerate(LAYERS):
        for pkg in group:
            if name == pkg or name.startswith(pkg + "."):
                return i, pkg
    return None


def test_every_module_sits_in_a_layer():
    orphans = [m for m in _modules() if m != "hopper_rt" and _layer(m) is None]
    assert not orphans, f"modules outside every layer (add them to a subpackage): {orphans}"


def test_layers_only_point_down():
    modules = _modules()
    bad = []
    for name, path in modules.items():
        here = _layer(name)
        if here is None:
            continue
        for dep in _imports(name, path, modules):
            there = _layer(dep)
            if there is None or there[1] == here[1]:
                continue
            if there[0] <= here[0]:
                bad.append(f"{name} -> {dep}")
    assert not bad, "imports that point up a layer or across a layer:\n" + "\n".join(sorted(bad))


def test_no_import_cycles():
    modules = _modules()
    graph = {m: _imports(m, p, modules) for m, p in modules.items()}
    # a package's __init__ re-exporting its own modules is not a cycle
    for m in graph:
        graph[m] = {d for d in graph[m] if not m.startswith(d + ".")}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in graph:
        if v not in index:
            strong(v)
    assert not cycles, f"import cycles: {cycles}"


def test_old_top_level_names_are_gone(tmp_path):
    code = ("import importlib.util, sys\n"
            "bad = [n for n in ('drivers', 'calib', 'safety') if importlib.util.find_spec(n)]\n"
            "import hopper_rt.drivers, hopper_rt.calib, hopper_rt.safety\n"
            "sys.exit(f'importable: {bad}' if bad else 0)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_plc_sources_ship_as_package_data():
    from importlib import resources

    names = {p.name for p in (resources.files("hopper_rt.drivers") / "plc").iterdir()}
    assert {"MAIN.st", "GVL_Hopper.st"} <= names


def _readme_layout_rows() -> list[tuple[list[str], set[str]]]:
    """The README's layout table: each row's folders and the ``.py`` files it names."""
    import re

    text = (ROOT / "README.md").read_text()
    table = text.split("| layer (top to bottom) |", 1)[1].split("\n\n", 1)[0]
    rows = []
    for line in table.splitlines()[2:]:
        cells = line.strip().strip("|").split("|")
        folders = [f for f in re.findall(r"`([\w/]+/)`", cells[1])]
        rows.append((folders, set(re.findall(r"`([\w]+\.py)`", "|".join(cells[2:])))))
    return rows


def test_the_readme_layout_table_matches_the_tree():
    rows = _readme_layout_rows()
    listed = {f for folders, _ in rows for f in folders}
    tops = {Path(folder).as_posix() + "/" for folder in
            tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
                "package-dir"].values()}
    subpackages = {p.parent.relative_to(ROOT).as_posix() + "/"
                   for p in (ROOT / "hopper_rt").glob("*/__init__.py")}
    assert (tops - {"hopper_rt/"}) | subpackages | {"tools/"} <= listed, "a package is missing"
    for folders, named in rows:
        files = {p.name for f in folders for p in (ROOT / f).glob("*.py")} - {"__init__.py"}
        assert named - files == set(), f"{folders}: listed but not in the tree"
        assert files - named == set(), f"{folders}: in the tree but not in the README's table"
