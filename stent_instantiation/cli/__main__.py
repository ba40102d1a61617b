"""Run the ``stent-instantiation`` command as ``python -m stent_instantiation.cli``."""

import sys

from stent_instantiation.cli.main import main

sys.exit(main())
