"""rascal-reduce: offline reduction of rotor-blade motion for the RASCAL UH-60.

The package is organised as one module (or subpackage) per pipeline stage, see
``docs/architecture.md``. The numerics are pure functions over arrays; only
:mod:`rascal_reduce.flightlog`, the writers and :mod:`rascal_reduce.cli` touch files.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rascal-reduce")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
