"""Offline evaluation: the paper's protocol, the detector's held-out set, run comparison.

Owns metrics, the evaluation protocols and their reports (JSON, Markdown, plots).

May import: every core package, ``sim``, matplotlib. Never imports ROS; nothing on the
frame path imports it.
"""
