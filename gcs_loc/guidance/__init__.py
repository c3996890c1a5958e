"""Guidance: how a vetted plan becomes setpoints, and how a flight ends.

* :mod:`gcs_loc.guidance.pursuit` — :class:`PursuitCommander`, pure pursuit along each drone's
  commanded segment (the live service and the lockstep experiments fly the same one);
* :mod:`gcs_loc.guidance.safety` — :class:`SetpointGuard` (vets a plan's step against the
  mission's constraints), :func:`closing_pairs` (the runtime separation stop) and
  :func:`return_all_to_launch` (the closing RTL over the link).
"""

from gcs_loc.guidance.pursuit import PursuitCommander
from gcs_loc.guidance.safety import SetpointGuard, closing_pairs, return_all_to_launch

__all__ = ["PursuitCommander", "SetpointGuard", "closing_pairs", "return_all_to_launch"]
