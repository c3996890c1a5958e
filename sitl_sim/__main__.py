"""``python -m sitl_sim`` is ``sitl-sim``."""

import sys

from sitl_sim.cli import main

sys.exit(main())
