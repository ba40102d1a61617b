"""Stage 2 of the frame path: detected 2D marker centres -> (segment, marker type).

Owns the automatic marker classification with its status and confidence.

May import: ``geometry``, ``pose``, ``errors``, numpy, scipy. Never imports ``detect``,
``shape``, ``evaluation``, ``sim`` or ROS.
"""
