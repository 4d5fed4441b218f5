"""Build of hopper_rt: the package (pyproject.toml), plus its optional compiled core.

All parts optional: the tick modules compiled by Cython (below), the simulator's compiled step
``hopper_rt.core._simcore`` and HopperModel's compiled terms ``hopper_rt.core._modelcore`` (C++
from ``hopper_rt/core/_simcore.cpp`` and ``_modelcore.cpp``, both building the model's tree with
``_pinmodel.hpp``, bound with nanobind, on Pinocchio's headers from the ``libpinocchio`` wheel
and Eigen's from ``cmeel-eigen``: all build requirements in ``pyproject.toml``; header-only, so
the extensions do not depend on the installed Pinocchio's binary). Without a C++ compiler or
those headers they are left out and the Python simulator and terms run (``Simulator.core`` and
``HopperModel.terms_core`` say which).

The modules listed in ``hopper_rt/core/compiled.py`` (``COMPILED_MODULES``) are compiled by
Cython from their own ``.py`` source (pure-Python mode) into extension modules beside them, with
the types of the augmenting ``.pxd`` beside a source where there is one. The
compiled core is optional: with ``HOPPER_RT_PURE_PYTHON=1`` set, without Cython, or when the C
compiler is missing or fails (``CC=/bin/false``), the build says so and the package installs
without it; the Python sources then run (``hopper run`` and ``hopper bench`` say which path
runs). Nothing is downloaded but the build requirements in ``pyproject.toml``.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import json
import os
import shutil
import sys
import tomllib
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
LIST = ROOT / "hopper_rt" / "core" / "compiled.py"


def _literal(path: Path, name: str) -> object:
    """Return the value of the module-level literal ``name`` in ``path`` (without importing it)."""
    for node in ast.parse(path.read_text()).body:
        target = node.target if isinstance(node, ast.AnnAssign) else (
            node.targets[0] if isinstance(node, ast.Assign) else None)
        if isinstance(target, ast.Name) and target.id == name and node.value is not None:
            return ast.literal_eval(node.value)
    raise RuntimeError(f"{path}: no literal {name}")


PURE_ENV = str(_literal(LIST, "PURE_ENV"))
MANIFEST = str(_literal(LIST, "MANIFEST"))
PXD_DIR = ROOT / "build" / "cython" / "pxd"
"""Where the build puts each module's augmenting ``.pxd`` under its import name: Cython finds a
module's ``.pxd`` by that name, and ``drivers/``, ``safety/`` install under another."""


def _source_digest(path: Path) -> str:
    """The digest ``hopper_rt.core.compiled`` checks (its own function, loaded from the file)."""
    spec = importlib.util.spec_from_file_location("_hopper_rt_compiled", LIST)
    if spec is None or spec.loader is None:
        raise RuntimeError(f"{LIST}: cannot be loaded")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return str(mod.source_digest(path))


def _source(module: str, package_dirs: dict[str, str]) -> str:
    """Return the ``.py`` file of ``module`` under the package-dir mapping of pyproject.toml."""
    pkg, _, leaf = module.rpartition(".")
    folder = package_dirs.get(pkg, pkg.replace(".", "/"))
    return f"{folder}/{leaf}.py"


def _log(text: str) -> None:
    print(f"hopper_rt build: {text}", file=sys.stderr)


def _pure_requested() -> bool:
    """Tell whether :data:`PURE_ENV` asks for no compiled parts (as hopper_rt.core.compiled)."""
    return os.environ.get(PURE_ENV, "").strip().lower() not in ("", "0", "false", "no")


def compiled_extensions() -> list[Extension]:
    """Return the Cython extensions, or none (saying why) when the compiled core is not wanted."""
    if _pure_requested():
        _log(f"{PURE_ENV} is set: no compiled core, the Python sources run")
        return []
    try:
        from Cython.Build import cythonize
    except ImportError:
        _log("Cython is not installed: no compiled core, the Python sources run")
        return []
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    dirs = dict(conf.get("package-dir", {}))
    # IEEE arithmetic as Python does it: no fused multiply-add, so both paths agree to the bit
    args = [] if sys.platform == "win32" else ["-O2", "-ffp-contract=off"]
    modules = list(_literal(LIST, "COMPILED_MODULES"))  # type: ignore[arg-type]
    exts = [Extension(m, [_source(m, dirs)], optional=True, extra_compile_args=args)
            for m in modules]
    shutil.rmtree(PXD_DIR, ignore_errors=True)
    for m in modules:
        pxd = (ROOT / _source(m, dirs)).with_suffix(".pxd")
        if pxd.exists():
            target = PXD_DIR.joinpath(*m.split(".")).with_suffix(".pxd")
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(pxd, target)
            for parent in target.parents:  # packages, for Cython's search by import name
                if parent == PXD_DIR:
                    break
                (parent / "__init__.pxd").touch()
    exts = cythonize(exts, build_dir="build/cython", quiet=True, include_path=[str(PXD_DIR)],
                     compiler_directives={"language_level": 3, "binding": True,
                                          "embedsignature": True})
    for ext in exts:
        ext.optional = True  # cythonize drops it: a failed compile must not fail the install
    return exts


SIMCORE = "hopper_rt.core._simcore"
SIMCORE_SOURCE = "hopper_rt/core/_simcore.cpp"
MODELCORE = "hopper_rt.core._modelcore"  # HopperModel's terms (compiled.TERMS_CORE)
PINMODEL_HEADER = "hopper_rt/core/_pinmodel.hpp"  # the tree both build, included by both
PLANT_HEADER = "hopper_rt/core/_plant_abi.hpp"  # the plant as C calls: both include it
TICK_PARTS = tuple(f"hopper_rt/core/_tick_{part}.cpp"
                   for part in ("estimator", "controller", "supervisor", "fused"))
"""The compiled tick's parts, in the terms' extension (the controller uses the terms)."""
CPP_SOURCES = {SIMCORE: (SIMCORE_SOURCE, PINMODEL_HEADER, PLANT_HEADER),
               MODELCORE: ("hopper_rt/core/_modelcore.cpp", *TICK_PARTS,
                           "hopper_rt/core/_logformat.cpp", PINMODEL_HEADER,
                           "hopper_rt/core/_tick.hpp", "hopper_rt/core/_tick_estimator.hpp",
                           "hopper_rt/core/_tick_controller.hpp",
                           "hopper_rt/core/_tick_supervisor.hpp",
                           "hopper_rt/core/_tick_py.hpp", PLANT_HEADER)}
"""Each C++ extension: its sources (``.cpp``, compiled), then the headers of ours they include
(``.hpp``); the build hashes all of them in this order."""


def _distribution_path(dist: str, suffix: str) -> Path | None:
    """Return the file of the installed distribution ``dist`` whose path ends with ``suffix``."""
    import importlib.metadata as md

    try:
        files = md.files(dist) or []
    except md.PackageNotFoundError:
        return None
    for f in files:
        if str(f).replace("\\", "/").endswith(suffix):
            return Path(str(f.locate())).resolve()
    return None


def cpp_extensions() -> list[Extension]:
    """Return the C++ extensions (the simulator's step, the model's terms), or none (saying why)."""
    if _pure_requested():
        _log(f"{PURE_ENV} is set: no compiled simulator step or model terms")
        return []
    try:
        import nanobind
    except ImportError:
        _log("nanobind is not installed: no compiled simulator step or model terms, the Python "
             "ones run")
        return []
    pin_h = _distribution_path("libpinocchio", "include/pinocchio/multibody.hpp")
    eigen_h = _distribution_path("cmeel-eigen", "include/eigen3/Eigen/Core")
    boost_h = _distribution_path("cmeel-boost", "include/boost/version.hpp")
    if pin_h is None or eigen_h is None or boost_h is None:
        missing = [n for n, h in (("libpinocchio", pin_h), ("cmeel-eigen", eigen_h),
                                  ("cmeel-boost", boost_h)) if h is None]
        _log(f"no headers of {', '.join(missing)}: no compiled simulator step or model terms")
        return []
    nb_dir = Path(nanobind.__file__).resolve().parent
    includes = [str(nanobind.include_dir()), str(nb_dir / "ext" / "robin_map" / "include"),
                str(eigen_h.parents[1]), str(pin_h.parents[1]), str(boost_h.parents[1])]
    if sys.platform == "win32":
        args = ["/std:c++17", "/O2", "/bigobj"]
    else:  # no fused multiply-add: the arithmetic of the Python path, so both agree to 1e-9
        args = ["-std=c++17", "-O2", "-ffp-contract=off", "-fvisibility=hidden", "-g0",
                "-fno-strict-aliasing", "-Wno-deprecated-declarations"]  # nanobind's flags
    defines = [("NDEBUG", "1"), ("EIGEN_MPL2_ONLY", "1"), ("BOOST_MPL_LIMIT_LIST_SIZE", "30"),
               ("BOOST_MPL_LIMIT_VECTOR_SIZE", "30"),
               ("BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", "1"),
               ("BOOST_FUSION_INVOKE_MAX_ARITY", "12")]  # Pinocchio's own settings
    return [Extension(name, [s for s in sources if s.endswith(".cpp")]
                      + [str(nb_dir / "src" / "nb_combined.cpp")],
                      depends=[s for s in sources if not s.endswith(".cpp")],
                      include_dirs=includes, define_macros=defines,
                      extra_compile_args=args, language="c++", optional=True)
            for name, sources in CPP_SOURCES.items()]


JOBS_ENV = "HOPPER_RT_BUILD_JOBS"
"""How many extensions to compile at once (default :func:`build_jobs`; ``1``: one by one)."""
GB_PER_JOB = 5
"""Memory one compile may take: g++ on ``_simcore.cpp`` (Pinocchio's templates) peaks at 4.4 GB."""


def build_jobs() -> int:
    """The number of extensions to compile at once.

    :data:`JOBS_ENV` if set, else one per core, as many as the memory holds at
    :data:`GB_PER_JOB` each (2 on CI's 2 cores and 24 GB).
    """
    asked = os.environ.get(JOBS_ENV, "").strip()
    if asked:
        try:
            return max(int(asked), 1)
        except ValueError:
            raise SystemExit(f"{JOBS_ENV}={asked!r}: not a number of jobs") from None
    jobs = os.cpu_count() or 1
    try:
        memory_gb = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 2**30
        jobs = min(jobs, max(int(memory_gb // GB_PER_JOB), 1))
    except (AttributeError, ValueError, OSError):  # no sysconf (Windows): one by one
        jobs = 1
    return jobs


class BuildCompiledCore(build_ext):
    """build_ext that records which sources it compiled (``MANIFEST`` beside compiled.py).

    It compiles :func:`build_jobs` extensions at once unless ``-j``/``--parallel`` says. A
    module whose compile failed (no compiler) is left out, so its stale extension from an
    earlier build is not used either.
    """

    def finalize_options(self) -> None:
        """Take the number of parallel compiles from :func:`build_jobs` unless given."""
        super().finalize_options()
        if not self.parallel:
            jobs = build_jobs()
            self.parallel = jobs if jobs > 1 else None

    def run(self) -> None:
        """Build the extensions, then write the manifest."""
        self._built: dict[str, str] = {}
        super().run()
        self._write_manifest()

    def build_extension(self, ext: Extension) -> None:
        """Build one extension and record the hash of its source."""
        super().build_extension(ext)  # raises on failure (then build_ext skips the optional ext)
        if ext.name in CPP_SOURCES:
            digest = hashlib.sha256()
            for src in CPP_SOURCES[ext.name]:  # as hopper_rt.core.compiled.stale_reason hashes them
                digest.update((ROOT / src).read_bytes())
            self._built[ext.name] = digest.hexdigest()
        else:
            src = ROOT / _source(ext.name, dict(self.distribution.package_dir or {}))
            self._built[ext.name] = _source_digest(src)

    def _write_manifest(self) -> None:
        target = Path(self.get_ext_fullpath("hopper_rt.core.compiled")).with_name(MANIFEST)
        target.parent.mkdir(parents=True, exist_ok=True)
        record = dict(self._built)
        if ONLY_ENV in os.environ and target.exists():
            # a partial build: the other modules keep what they were built from
            record = json.loads(target.read_text())
            for ext in self.extensions:
                record.pop(ext.name, None)
            record.update(self._built)
        target.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
        missing = sorted(set(e.name for e in self.extensions) - set(self._built))
        if missing:
            _log("not compiled (no working C compiler?): " + ", ".join(missing)
                 + "; the Python sources run for them")
        else:
            _log(f"compiled core built: {len(self._built)} modules")


ONLY_ENV = "HOPPER_RT_BUILD_ONLY"
"""Comma-separated extension names: build only those (``python setup.py build_ext --inplace``
while working on one of them; the manifest keeps the others' records)."""


def selected(exts: list[Extension]) -> list[Extension]:
    """Return the extensions :data:`ONLY_ENV` asks for (all when it is not set)."""
    only = {n.strip() for n in os.environ.get(ONLY_ENV, "").split(",") if n.strip()}
    if not only:
        return exts
    unknown = only - {e.name for e in exts}
    if unknown:
        raise SystemExit(f"{ONLY_ENV}: no extension {', '.join(sorted(unknown))}")
    return [e for e in exts if e.name in only]


setup(ext_modules=selected(compiled_extensions() + cpp_extensions()),
      cmdclass={"build_ext": BuildCompiledCore})
