"""The link layer: the only package that touches sockets (``docs/interfaces.md`` "Links").

::

    from gcs_loc.link import LinkHub, VehicleSpec, RssSample, PositionSample
    with LinkHub([VehicleSpec(1, "udpout:127.0.0.1:14550")], tlog_path=...) as hub:
        hub.wait_ready(10.0)
        hub.set_mode(1, 4); hub.arm(1); hub.takeoff(1, 20.0)
        hub.send_position_target(1, lat_deg, lon_deg, 20.0, vn_mps, ve_mps, 0.0)

    from gcs_loc.link.tlog import TlogWriter, read_tlog

See ``docs/link.md``.
"""

from gcs_loc.link.base import (
    GCS_COMPID,
    GCS_SYSID,
    LinkEvent,
    PositionSample,
    RssSample,
    VehicleSpec,
    VehicleState,
)
from gcs_loc.link.hub import LinkHub
from gcs_loc.link.tlog import TlogRecord, TlogWriter, read_tlog

__all__ = [
    "LinkHub",
    "VehicleSpec",
    "VehicleState",
    "RssSample",
    "PositionSample",
    "LinkEvent",
    "GCS_SYSID",
    "GCS_COMPID",
    "TlogWriter",
    "TlogRecord",
    "read_tlog",
]
