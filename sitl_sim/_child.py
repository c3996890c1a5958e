"""Entry point of the swarm's child process (``python -m sitl_sim._child``): see
:mod:`sitl_sim.process`. A module of its own so that ``sitl_sim``'s package import does not
load it before ``runpy`` runs it."""

import sys

from sitl_sim.process import child_main

if __name__ == "__main__":  # pragma: no cover - runs in the child
    sys.exit(child_main())
