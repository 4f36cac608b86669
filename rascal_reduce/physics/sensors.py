"""The blade accelerometers' channel names, written down once (ICD section 2, "Sensors:
Accelerometers (4 per blade)"; the fields of the ``/blade/{k}/accel`` topic's
``rascal.AccelBlock``, ICD section 3).

* ``f1``, ``f2``: the flap accelerometers, sensitive axis ``+z_B`` (normal to the chord),
  at radii ``r_f1 < r_f2`` from the shaft;
* ``l1``, ``l2``: the lag accelerometers, sensitive axis ``-y_B`` (along the chord,
  positive towards the trailing edge), at radii ``r_l1 < r_l2``.

The order is the ICD's field order of the AccelBlock (section 3; protobuf field numbers
3 to 6). The same names key the per-blade ``accelerometers`` entries of ``summary.json``
(ICD section 6).
"""

from __future__ import annotations

__all__ = ["ACCEL_CHANNELS", "FLAP_CHANNELS", "LAG_CHANNELS"]

#: the flap accelerometers (sensitive axis +z_B), inboard first
FLAP_CHANNELS: tuple[str, str] = ("f1", "f2")
#: the lag accelerometers (sensitive axis -y_B), inboard first
LAG_CHANNELS: tuple[str, str] = ("l1", "l2")
#: all four accelerometers of a blade, in ICD order
ACCEL_CHANNELS: tuple[str, str, str, str] = (*FLAP_CHANNELS, *LAG_CHANNELS)
