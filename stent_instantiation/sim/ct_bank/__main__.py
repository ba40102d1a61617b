"""``python -m stent_instantiation.sim.ct_bank``: build the background bank (see :mod:`.cli`)."""

from stent_instantiation.sim.ct_bank.cli import main

raise SystemExit(main())
