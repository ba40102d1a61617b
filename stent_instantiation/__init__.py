"""Real-time 3D shape instantiation of fenestrated stent grafts from one fluoroscopy frame.

The core (everything in this package except ``nodes/``) depends on numpy, scipy, OpenCV,
trimesh and PyYAML only; it never imports ROS. See DESIGN.md for the layers, frames and
units (millimetres and radians inside the code).
"""

__version__ = "0.1.0"
