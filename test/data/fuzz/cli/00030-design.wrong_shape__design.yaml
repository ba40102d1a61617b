name: fenestrated
description: Fenestrated main body like the paper's S2 (22-30 mm diameter, 117 mm
  height)
segment_defaults:
  sine_cycles: 5
  vertices: 720
segments: {}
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
