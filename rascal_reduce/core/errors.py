"""The one exception hierarchy of rascal-reduce.

Every error the library raises on purpose is a :class:`RascalError`. Each subclass also
inherits the built-in exception it refines, so callers that catch ``ValueError`` or
``OSError`` keep working. The CLI turns these into exit codes at exactly one boundary
(:func:`rascal_reduce.cli.main`): input errors exit 2, runtime failures exit 1.

Messages are one line. They quote the bad value and name the file, topic, field or key,
and say what was expected.
"""

from __future__ import annotations


class RascalError(Exception):
    """Base class of every deliberate rascal-reduce error."""

    #: process exit code the CLI uses for this error
    exit_code: int = 1


class InputError(RascalError, ValueError):
    """Bad input: a file, a field or an option that cannot be used. Exit code 2."""

    exit_code = 2


class FlightLogError(InputError):
    """A flight log (MCAP) that cannot be read, or that breaks the ICD."""


class NoICDTopicsError(FlightLogError):
    """An MCAP file with no channel on an ICD topic: readable, but not a flight log of
    the ICD (``inspect`` lists what it holds)."""


class ConfigError(InputError):
    """An aircraft configuration (TOML) that is malformed or non-physical."""


class CalibrationError(InputError):
    """A laser calibration or hangar data set that cannot be used."""


class OutputExistsError(InputError):
    """An output that exists and would be clobbered without ``--overwrite``."""


class BatchLockedError(InputError):
    """Another batch holds the output folder's lock."""


class ReductionError(RascalError, RuntimeError):
    """A failure while reducing valid input. Exit code 1."""


class RascalWarning(UserWarning):
    """Base class of rascal-reduce's own warnings (numerical trouble, recovered input)."""


class TruncatedFlightWarning(RascalWarning):
    """The flight log ends early or has damaged chunks; it was read up to the break."""


class AssumptionWarning(RascalWarning):
    """Something was assumed in place of data: the ICD's static hub force, a hub force
    bridged across a gap, a noise level or a track offset that could not be measured.
    Each is listed in ``summary.json`` ``warnings`` (``docs/faults.md``)."""


class ConfigurationMismatchWarning(RascalWarning):
    """The flight's metadata records the aircraft configuration it was made with
    (``aircraft_config``, docs/icd-extensions.md), and the run's configuration differs
    from it."""


class SensorFaultWarning(RascalWarning):
    """A sensor's data changed how it is used: a reversed accelerometer corrected, an
    implausible scale factor's channel excluded, a scale factor that could not be fitted."""


class ExtrapolationWarning(RascalWarning):
    """Laser samples beyond the hangar grid: extrapolated within the calibration's margin,
    or beyond it replaced by another source (``docs/calibration.md``, cal. 2)."""
