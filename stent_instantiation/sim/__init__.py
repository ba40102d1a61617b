"""Fluoroscopy simulator with exact ground truth (deployment, C-arm, X-ray image formation).

No public data set of marked stent grafts exists; this package makes the marker network's
training data, the evaluation protocol, the demo and the recorded bags.
"""
