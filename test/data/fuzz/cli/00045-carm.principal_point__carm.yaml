name: flat_panel_512
source_to_detector_mm: 1195.0
source_to_isocenter_mm: 785.0
pixel_spacing_mm: 0.7734375
image_size_px:
- 512
- 512
principal_point_px:
- 1
- 2
- 3
primary_angle_deg: 0.0
secondary_angle_deg: 0.0
