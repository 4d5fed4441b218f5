"""hopper_rt: control runtime, drivers and model-calibration tools for a planar hopping leg."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from hopper_rt.core.compiled import install_finder

try:
    __version__ = version("hopper_rt")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+source"

install_finder()  # the compiled tick modules, or their Python sources (hopper_rt.core.compiled)

__all__ = ["__version__"]
