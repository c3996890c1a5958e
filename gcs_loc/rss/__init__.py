"""RSS measurement model, Fisher information, CRLB and maximum-likelihood localisation.

Public API (contract, ``docs/contracts.md`` §7)::

    model = LogDistanceRssModel(p0_dbm=30.0, gamma=2.5, alpha=1.0, sigma0_db=0.13)
    model.mean_dbm(d_m); model.std_db(d_m)
    model.simulate(uav_m, target_m, rng)                 # (..., M)
    model.fim(uav_m, target_m, unknown_p0=False)         # (..., 2, 2) or (..., 3, 3)
    model.crlb(uav_m, target_m, unknown_p0=False)        # (..., 2, 2)
    model.a_criterion(uav_m, target_m, unknown_p0=False) # (...,)
    locate(rss_dbm, uav_m, model, unknown_p0=False, rng=None) -> Fix
"""

from gcs_loc.rss.locate import Fix, locate
from gcs_loc.rss.model import LogDistanceRssModel, slant_geometry

__all__ = ["LogDistanceRssModel", "Fix", "locate", "slant_geometry"]
