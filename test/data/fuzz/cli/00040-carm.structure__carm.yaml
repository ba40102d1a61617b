# A flat-panel angiography C-arm (typical of a floor- or ceiling-mounted interventional
# system), detector read out binned to 512 x 512 as the paper's 512 x 512 fluoroscopy
# frames. Keys and units: DESIGN.md ("Contracts") and stent_instantiation/geometry/carm.py.
name: flat_panel_512
# Focal spot to detector distance along the central ray (SID), mm.
source_to_detector_mm: 1195.0
# Focal spot to isocenter distance (SOD), mm; magnification at the isocenter 1195/785 = 1.52.
source_to_isocenter_mm: 785.0
# Pixel pitch at the detector, mm: a 396 mm wide detector binned to 512 pixels
# (396 / 512 = 0.7734375 mm), square pixels. Focal length f = 1195 / 0.7734375 = 1545 px.
pixel_spacing_mm: 0.7734375
# [width, height] in pixels.
image_size_px: [512, 512]
# [u, v] where the central ray meets the detector: the image centre ((512 - 1) / 2).
principal_point_px: [255.5, 255.5]
# LAO positive, RAO negative (degrees); 0 with secondary 0 is the AP view.
primary_angle_deg: 0.0
# CRAN positive, CAUD negative (degrees).
secondary_angle_deg: 0.0

pixel_spacing_mm: 0.5
