"""The compiled core: which modules are compiled, and which path (compiled or Python) runs.

The tick's modules are plain Python and the only source of each law. When the package is
installed with a C compiler, ``setup.py`` also compiles each module of
:data:`COMPILED_MODULES` with Cython (pure-Python mode: the same ``.py`` file, no second
language; the types the compiled core needs are in an augmenting ``.pxd`` beside the
module, which Python never reads), and the extension module sits beside its source. Without a
compiler, or with ``HOPPER_RT_PURE_PYTHON=1`` set while installing, nothing is compiled and the
package is the same without them.

Which one an import gets is decided here, by a finder that ``hopper_rt/__init__.py`` installs:

- ``HOPPER_RT_PURE_PYTHON=1`` at run time: every module from its ``.py`` source (the reference
  path; the test suite passes on either);
- otherwise the compiled module, if it was built from the source that is there now (the build
  records each source's SHA-256 in :data:`MANIFEST`); a source edited after the build (an
  editable install) runs as Python, and :func:`status` says which and why, until
  ``pip install -e .`` compiles it again.

``hopper run`` and ``hopper bench`` print :func:`describe`. This module imports nothing heavy
(``hopper --help`` stays light) and is read by ``setup.py`` without importing the package.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

__all__ = ["COMPILED_MODULES", "PURE_ENV", "MANIFEST", "install_finder", "status", "describe",
           "source_path", "source_digest", "load_source"]

COMPILED_MODULES: tuple[str, ...] = (
    "hopper_rt.core.clock",
    "hopper_rt.core.types",
    "hopper_rt.core.model",
    "hopper_rt.control.contact",
    "hopper_rt.control.estimator",
    "hopper_rt.control.kalman",
    "hopper_rt.control.controller",
    "hopper_rt.safety.supervisor",
    "hopper_rt.drivers.base",
    "hopper_rt.drivers.sim",
    "hopper_rt.drivers.replay",
    "hopper_rt.logs.store",
    "hopper_rt.runtime.loop",
    "hopper_rt.runtime.replay",
)
"""The modules compiled by Cython from their own ``.py`` source (import names)."""

PURE_ENV = "HOPPER_RT_PURE_PYTHON"
"""Set to 1 while installing: compile nothing; set to 1 at run time: run the Python sources."""

MANIFEST = "_compiled_manifest.json"
"""Written by the build beside this module: ``{module: sha256 of the source it compiled}``."""


def pure_requested() -> bool:
    """Tell whether :data:`PURE_ENV` asks for the Python path (any value but "", 0, false)."""
    return os.environ.get(PURE_ENV, "").strip().lower() not in ("", "0", "false", "no")


def source_digest(path: Path) -> str:
    """SHA-256 of a module's ``.py`` source and, if there is one, the ``.pxd`` beside it.

    The ``.pxd`` holds only the compiled core's types (Cython's "augmenting .pxd"); a change
    to either means the extension module was built from something else. ``setup.py`` records
    the same digest (it loads this module from its file).
    """
    h = hashlib.sha256(path.read_bytes())
    pxd = path.with_suffix(".pxd")
    if pxd.exists():
        h.update(b"\0pxd\0" + pxd.read_bytes())
    return h.hexdigest()


class _Chooser(importlib.abc.MetaPathFinder):
    """Gives each module of :data:`COMPILED_MODULES` its compiled or its Python form."""

    def __init__(self) -> None:
        self.chosen: dict[str, dict[str, Any]] = {}
        self._manifest: dict[str, str] | None = None

    def manifest(self) -> dict[str, str]:
        if self._manifest is None:
            path = Path(__file__).with_name(MANIFEST)
            try:
                self._manifest = dict(json.loads(path.read_text()))
            except (OSError, ValueError):
                self._manifest = {}
        return self._manifest

    def find_spec(self, fullname: str, path: Any = None, target: ModuleType | None = None
                  ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in COMPILED_MODULES:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.origin is None:
            return None
        origin = Path(spec.origin)
        source = origin.with_name(fullname.rpartition(".")[2] + ".py")
        compiled = isinstance(spec.loader, importlib.machinery.ExtensionFileLoader)
        if not compiled:
            self.chosen[fullname] = {"compiled": False, "reason": "not built"}
            return spec
        reason = ""
        if pure_requested():
            reason = f"{PURE_ENV} is set"
        elif source.exists() and self.manifest().get(fullname) != source_digest(source):
            reason = "its source changed after the build (pip install -e . compiles it again)"
        if not reason:
            self.chosen[fullname] = {"compiled": True, "reason": "", "file": str(origin)}
            return spec
        self.chosen[fullname] = {"compiled": False, "reason": reason}
        return importlib.util.spec_from_file_location(fullname, source,
                                                      submodule_search_locations=None)


_CHOOSER = _Chooser()


def install_finder() -> None:
    """Put the chooser in front of the import system (idempotent)."""
    if _CHOOSER not in sys.meta_path:
        sys.meta_path.insert(0, _CHOOSER)


def source_path(name: str) -> Path:
    """Return the ``.py`` source of a module of :data:`COMPILED_MODULES` (whichever runs)."""
    mod = sys.modules.get(name) or importlib.import_module(name)
    return Path(mod.__file__ or "").with_name(name.rpartition(".")[2] + ".py")


def load_source(name: str) -> ModuleType:
    """Return a fresh module executed from the ``.py`` source of ``name`` (the Python path).

    Named ``name + "__python"``; for the equality tests of the two paths in one process.
    """
    source = source_path(name)
    mod = ModuleType(name + "__python")
    mod.__file__ = str(source)
    sys.modules[mod.__name__] = mod  # dataclasses look their module up
    exec(compile(source.read_text(), str(source), "exec"), mod.__dict__)  # noqa: S102
    return mod


def status(import_all: bool = True) -> dict[str, Any]:
    """Return which path runs: ``{"path", "compiled", "python", "reasons"}``.

    Args:
        import_all: import every module of :data:`COMPILED_MODULES` first (otherwise only
            those imported so far are reported).

    ``path`` is ``compiled`` when every module runs compiled, ``python`` when none does,
    ``mixed`` otherwise; ``reasons`` gives, per module on the Python path, why.

    """
    if import_all:
        for name in COMPILED_MODULES:
            importlib.import_module(name)
    chosen = {n: _CHOOSER.chosen.get(n, {"compiled": False, "reason": "imported before the "
                                                                     "chooser"})
              for n in COMPILED_MODULES if n in sys.modules}
    on = sorted(n for n, c in chosen.items() if c["compiled"])
    off = sorted(n for n, c in chosen.items() if not c["compiled"])
    path = "compiled" if on and not off else ("python" if not on else "mixed")
    return {"path": path, "compiled": on, "python": off,
            "reasons": {n: chosen[n]["reason"] for n in off}}


def describe(info: dict[str, Any] | None = None) -> str:
    """One line for a summary, e.g. ``compiled (Cython): 4 of 4 tick modules``."""
    info = info or status()
    n = len(COMPILED_MODULES)
    if info["path"] == "compiled":
        return f"compiled (Cython): {len(info['compiled'])} of {n} tick modules"
    reasons = sorted(set(info["reasons"].values()))
    why = "; ".join(reasons) if reasons else "not built"
    if info["path"] == "python":
        return f"pure Python ({why})"
    short = ", ".join(m.rpartition(".")[2] for m in info["python"])
    return f"mixed: {len(info['compiled'])} of {n} compiled, Python: {short} ({why})"
