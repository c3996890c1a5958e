"""Test lanes (pyproject.toml's markers): ``make test`` runs everything, ``make unit-fast`` only
``-m "not integration and not slow"``. Each test file marks its own tests; this checks one rule
it can see: a test that asks for a fixture starting a SITL swarm or worker processes is marked
``integration``, so that the fast lane never starts one.
"""

from __future__ import annotations

import pytest

# fixtures that start a swarm on loopback UDP ports, a process pool or a Ray session
INTEGRATION_FIXTURES = frozenset({"swarm1", "experiment_outputs", "local_engine", "ray_engine"})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    unmarked = [item.nodeid for item in items
                if INTEGRATION_FIXTURES.intersection(getattr(item, "fixturenames", ()))
                and item.get_closest_marker("integration") is None]
    if unmarked:
        raise pytest.UsageError("not marked @pytest.mark.integration but starting a swarm or "
                                "worker processes: " + ", ".join(unmarked))
