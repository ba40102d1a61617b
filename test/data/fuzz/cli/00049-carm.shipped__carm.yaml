# The flat panel of flat_panel_512.yaml read out at 1024 x 1024 (2 x 2 binning instead of
# 4 x 4): the same geometry and field of view with pixels half as wide. Frames of this
# C-arm are resampled to the marker network's pixel size (docs/detection.md). Keys and
# units: DESIGN.md ("Contracts") and stent_instantiation/geometry/carm.py.
name: flat_panel_1024
# Focal spot to detector distance along the central ray (SID), mm.
source_to_detector_mm: 1195.0
# Focal spot to isocenter distance (SOD), mm; magnification at the isocenter 1.52.
source_to_isocenter_mm: 785.0
# Pixel pitch at the detector, mm: the 396 mm wide detector at 1024 pixels (396 / 1024).
pixel_spacing_mm: 0.38671875
# [width, height] in pixels.
image_size_px: [1024, 1024]
# [u, v] where the central ray meets the detector: the image centre ((1024 - 1) / 2).
principal_point_px: [511.5, 511.5]
# LAO positive, RAO negative (degrees); 0 with secondary 0 is the AP view.
primary_angle_deg: 0.0
# CRAN positive, CAUD negative (degrees).
secondary_angle_deg: 0.0
