name: flat_panel_512
source_to_detector_mm: 1195.0
source_to_isocenter_mm: 785.0
pixel_spacing_mm: 0.7734375
image_size_px:
- 1000000
- 1000000
principal_point_px:
- 255.5
- 255.5
primary_angle_deg: 0.0
secondary_angle_deg: 0.0
