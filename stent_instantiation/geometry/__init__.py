"""Geometry of the design and the C-arm: what is known before any image arrives.

Owns the stent graft design model (``design``), fenestration and scallop shapes
(``holes``), reference meshes (``mesh``), point-to-mesh distance (``mesh_distance``) and
the C-arm projection model (``carm``).

May import: numpy, scipy, OpenCV, trimesh, PyYAML, ``stent_instantiation.errors`` and
``stent_instantiation.io``. Never imports another stage of the pipeline, nor ROS.
"""
