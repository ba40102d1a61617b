"""Stage 4 of the frame path: the whole deployed graft from its segment poses.

Owns the graft-gap interpolation (``graft_gap``), the whole-graft shape (``builder``)
and the catheter robot's targets (``targets``).

May import: ``geometry``, ``pose``, ``errors``, numpy, scipy, trimesh. Never imports
``detect``, ``classify``, ``evaluation``, ``sim`` or ROS.
"""
