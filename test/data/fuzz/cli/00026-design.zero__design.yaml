name: fenestrated
description: Fenestrated main body like the paper's S2 (22-30 mm diameter, 117 mm
  height)
segment_defaults:
  sine_cycles: 5
  vertices: 720
segments:
- height_mm: 18
  radius_distal_mm: 11.0
  radius_proximal_mm: 11.615
- height_mm: 18
  radius_distal_mm: 11.786
  radius_proximal_mm: 12.402
- height_mm: 19
  radius_distal_mm: 0
  radius_proximal_mm: 13.222
- height_mm: 20
  radius_distal_mm: 13.393
  radius_proximal_mm: 14.077
- height_mm: 22
  radius_distal_mm: 14.248
  radius_proximal_mm: 15.0
gaps_mm: 5.0
fenestrations:
- name: renal_right
  angle_deg: 95.0
  center_height_mm: 100.0
  diameter_mm: 6.0
- name: renal_left
  angle_deg: 265.0
  center_height_mm: 96.0
  width_mm: 6.0
  height_mm: 8.0
scallops:
- name: sma_scallop
  angle_deg: 0.0
  width_mm: 10.0
  depth_mm: 8.0
markers:
- type: 0
  angle_deg: 40.0
  height_mm: -6.0
- type: 1
  angle_deg: 120.0
  height_mm: 5.0
- type: 2
  angle_deg: 180.0
  height_mm: -1.0
- type: 3
  angle_deg: 230.0
  height_mm: 7.0
- type: 4
  angle_deg: 320.0
  height_mm: 2.0
marker_size_mm:
- 3.0
- 1.0
- 0.5
stent_wire_diameter_mm: 0.4
