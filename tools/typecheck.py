"""Type-check the installed layout with mypy: ``python tools/typecheck.py [mypy options]``.

The repository keeps ``drivers/``, ``calib/`` and ``safety/`` at its top level and installs them
as ``hopper_rt.drivers``, ``hopper_rt.calib`` and ``hopper_rt.safety`` (setuptools
``package-dir``). mypy maps files to modules by folder, so this script lays the package out as
installed (symbolic links in a temporary folder, read from pyproject.toml's ``package-dir``) and
runs ``mypy -p hopper_rt`` there. Exit code: mypy's.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def lay_out(target: Path) -> Path:
    """Symbolic links that arrange the sources as the installed package; returns its folder."""
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    dirs: dict[str, str] = conf["package-dir"]
    top = target / "hopper_rt"
    top.mkdir(parents=True)
    mapped = {name.split(".")[1] for name in dirs if name.count(".") == 1}
    for entry in (ROOT / dirs["hopper_rt"]).iterdir():
        if entry.name not in mapped and entry.name != "__pycache__":
            (top / entry.name).symlink_to(entry)
    for name, folder in dirs.items():
        if name != "hopper_rt":
            (top / name.split(".", 1)[1]).symlink_to(ROOT / folder)
    return top


def main(argv: list[str]) -> int:
    """Run mypy on the laid-out package with the project's configuration."""
    with tempfile.TemporaryDirectory() as tmp:
        lay_out(Path(tmp))
        cmd = [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
               "-p", "hopper_rt", *argv]
        return subprocess.run(cmd, cwd=tmp).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
