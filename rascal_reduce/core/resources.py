"""Locating the shipped ``calibrations/`` folder.

In a source checkout (``pip install -e .``) the folder sits beside the package. In a
wheel it is installed as package data under ``rascal_reduce/_calibrations``.
"""

from __future__ import annotations

from pathlib import Path


def calibrations_dir() -> Path:
    """The folder holding the shipped aircraft configuration and laser calibration."""
    package = Path(__file__).resolve().parent.parent
    for candidate in (package.parent / "calibrations", package / "_calibrations"):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError("the shipped calibrations/ folder is missing from this install")
