"""``python -m stent_instantiation.sim.radiographs``: build the real-radiograph bank."""

from __future__ import annotations

import sys

from stent_instantiation.sim.radiographs.build import main

sys.exit(main())
