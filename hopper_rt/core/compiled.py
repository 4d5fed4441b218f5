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

Beside them, two C++ extensions (``setup.py`` builds both with nanobind on Pinocchio's headers
when a C++ compiler is there): the simulator's step (``_simcore``, chosen in ``sim.py``) and
HopperModel's Pinocchio terms (:data:`TERMS_CORE`, chosen by :func:`terms_core`; off with
:data:`PURE_ENV` or :data:`TERMS_PYTHON_ENV` at run time, or when its sources changed after the
build). :func:`status` reports the terms' path too (key ``terms``).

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

__all__ = ["COMPILED_MODULES", "PURE_ENV", "SIM_PYTHON_ENV", "TERMS_PYTHON_ENV", "TERMS_CORE",
           "TICK_PYTHON_ENV", "tick_core", "flag_set",
           "TERMS_SOURCES", "MANIFEST", "install_finder", "status", "describe",
           "source_path", "source_digest", "load_source", "stale_reason", "terms_core"]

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

SIM_PYTHON_ENV = "HOPPER_RT_SIM_PYTHON"
"""Set to 1 at run time: the simulator's Python step, whatever :data:`PURE_ENV` says (to compare
the tick's two paths on the same plant)."""

TERMS_PYTHON_ENV = "HOPPER_RT_TERMS_PYTHON"
"""Set to 1 at run time: :class:`~hopper_rt.core.model.HopperModel`'s Python/Pinocchio terms,
whatever :data:`PURE_ENV` says (to compare its two paths in one process)."""

TICK_PYTHON_ENV = "HOPPER_RT_TICK_PYTHON"
"""Set to 1 at run time: the runtime runs the Python estimator, controller and supervisor, not
their fused C++ tick (:mod:`hopper_rt.runtime.tick`), whatever :data:`PURE_ENV` says."""

TERMS_CORE = "hopper_rt.core._modelcore"
"""The C++ extension of HopperModel's per-tick Pinocchio terms (built by ``setup.py``)."""

TERMS_SOURCES = ("_modelcore.cpp", "_tick_estimator.cpp", "_tick_controller.cpp",
                 "_tick_supervisor.cpp", "_tick_fused.cpp", "_logformat.cpp", "_pinmodel.hpp",
                 "_tick.hpp", "_tick_estimator.hpp", "_tick_controller.hpp",
                 "_tick_supervisor.hpp", "_tick_py.hpp", "_plant_abi.hpp")
"""Its sources beside this module, as ``setup.py`` lists them (the build records their SHA-256
together): the terms, the compiled tick's parts, the log CSV's formatter, the headers (the last
the simulated plant's, shared with ``_simcore``)."""

MANIFEST = "_compiled_manifest.json"
"""Written by the build beside this module: ``{module: sha256 of the source it compiled}``."""


def pure_requested() -> bool:
    """Tell whether :data:`PURE_ENV` asks for the Python path (any value but "", 0, false)."""
    return flag_set(PURE_ENV)


def flag_set(name: str) -> bool:
    """Tell whether the environment variable ``name`` is set to anything but "", 0, false, no."""
    return os.environ.get(name, "").strip().lower() not in ("", "0", "false", "no")


def _sha256(*paths: Path) -> str:
    """SHA-256 of the files' bytes, one after the other (``setup.py`` hashes the same way)."""
    h = hashlib.sha256()
    for path in paths:
        h.update(path.read_bytes())
    return h.hexdigest()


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


def stale_reason(name: str, source: Path, *headers: Path) -> str:
    """Say why the built extension ``name`` must not run ("" if it may).

    It may if the build recorded (in :data:`MANIFEST`) the SHA-256 of the ``source`` (and the
    ``headers`` of ours it includes, hashed after it) that are there now; used for the C++
    extensions, which are imported by their own modules.
    """
    if not source.exists():
        return ""
    built = _CHOOSER.manifest().get(name)
    if built is None:
        return "not recorded by the build"
    if built != _sha256(source, *headers):
        return "its source changed after the build (pip install -e . compiles it again)"
    return ""


def terms_core() -> tuple[ModuleType | None, str]:
    """Return the extension of HopperModel's terms (:data:`TERMS_CORE`), or None and why not.

    None when :data:`PURE_ENV` or :data:`TERMS_PYTHON_ENV` is set, when it was not built, or
    when its sources changed after the build; :func:`status` reports the same (key ``terms``).
    """
    if pure_requested():
        return None, f"{PURE_ENV} is set"
    if flag_set(TERMS_PYTHON_ENV):
        return None, f"{TERMS_PYTHON_ENV} is set"
    try:
        mod = importlib.import_module(TERMS_CORE)
    except ImportError:
        return None, "the C++ terms are not built"
    here = Path(__file__).parent
    stale = stale_reason(TERMS_CORE, *(here / s for s in TERMS_SOURCES))
    return (None, stale) if stale else (mod, "")


def tick_core() -> tuple[ModuleType | None, str]:
    """Return the extension holding the fused C++ tick, or None and why not.

    It is the terms' extension (:func:`terms_core`, the controller's part needs the terms);
    None also when :data:`TICK_PYTHON_ENV` is set or the build has no ``TickCore``.
    """
    if flag_set(TICK_PYTHON_ENV):
        return None, f"{TICK_PYTHON_ENV} is set"
    mod, why = terms_core()
    if mod is None:
        return None, why
    if not hasattr(mod, "TickCore"):
        return None, "the C++ tick is not built"
    return mod, ""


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
    """Return which path runs: ``{"path", "compiled", "python", "reasons", "terms"}``.

    Args:
        import_all: import every module of :data:`COMPILED_MODULES` first (otherwise only
            those imported so far are reported).

    ``path`` is ``compiled`` when every module runs compiled, ``python`` when none does,
    ``mixed`` otherwise; ``reasons`` gives, per module on the Python path, why. ``terms`` says
    which path computes HopperModel's Pinocchio terms: ``{"compiled": bool, "reason": str}``
    (:func:`terms_core`).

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
    core, why = terms_core()
    tick, tick_why = tick_core()
    return {"path": path, "compiled": on, "python": off,
            "reasons": {n: chosen[n]["reason"] for n in off},
            "terms": {"compiled": core is not None, "reason": why},
            "tick": {"compiled": tick is not None, "reason": tick_why}}


def describe(info: dict[str, Any] | None = None) -> str:
    """One line for a summary.

    E.g. ``compiled (Cython): 11 of 11 tick modules; Pinocchio terms: C++``.
    """
    info = info or status()
    n = len(COMPILED_MODULES)
    terms, tick = info.get("terms"), info.get("tick")
    tail = "" if terms is None else (
        "; Pinocchio terms: C++" if terms["compiled"]
        else f"; Pinocchio terms: Python ({terms['reason']})")
    if tick is not None:
        tail += ("; tick: C++" if tick["compiled"] else f"; tick: Python ({tick['reason']})")
    if info["path"] == "compiled":
        return f"compiled (Cython): {len(info['compiled'])} of {n} tick modules{tail}"
    reasons = sorted(set(info["reasons"].values()))
    why = "; ".join(reasons) if reasons else "not built"
    if info["path"] == "python":
        return f"pure Python ({why}){tail}"
    short = ", ".join(m.rpartition(".")[2] for m in info["python"])
    return f"mixed: {len(info['compiled'])} of {n} compiled, Python: {short} ({why}){tail}"
