# Shape-coded variant of fenestrated.yaml (stent_instantiation.geometry.marker_shapes): the same
# geometry and marker positions, each marker type a distinct shape (type 0 the bar of
# marker_size_mm, 1 dot, 2 ring, 3 L, 4 cross; sizes: the shapes' defaults). Keep the
# rest identical to fenestrated.yaml.
# Sized like the reference paper's fenestrated graft S2 (Cook Medical): 22-30 mm
# diameter, 117 mm height, two fenestrations and a scallop (§II-E). The paper gives only
# the diameter range and the height; everything else is chosen (marked "chosen").
name: fenestrated_coded
description: Fenestrated main body like the paper's S2 (22-30 mm diameter, 117 mm height), shape-coded markers (one shape per type)
segment_defaults:
  sine_cycles: 5              # chosen
  vertices: 720               # chosen
# Five stents of 18-22 mm (chosen) and four 5 mm gaps (chosen) make 117 mm. The radius
# tapers linearly from 11 mm (distal) to 15 mm (proximal), r(z) = 11 + 4 z / 117; each
# stent's r_n and r_x are that line at its edges, so the derived graft radius is the taper.
segments:
  - {height_mm: 18, radius_distal_mm: 11.000, radius_proximal_mm: 11.615}
  - {height_mm: 18, radius_distal_mm: 11.786, radius_proximal_mm: 12.402}
  - {height_mm: 19, radius_distal_mm: 12.573, radius_proximal_mm: 13.222}
  - {height_mm: 20, radius_distal_mm: 13.393, radius_proximal_mm: 14.077}
  - {height_mm: 22, radius_distal_mm: 14.248, radius_proximal_mm: 15.000}
gaps_mm: 5.0
fenestrations:                # chosen (renal-like, small fenestrations)
  - {name: renal_right, angle_deg: 95.0, center_height_mm: 100.0, diameter_mm: 6.0}
  - {name: renal_left, angle_deg: 265.0, center_height_mm: 96.0, width_mm: 6.0, height_mm: 8.0}
scallops:                     # chosen (SMA-like)
  - {name: sma_scallop, angle_deg: 0.0, width_mm: 10.0, depth_mm: 8.0}
markers:                      # chosen pattern, the same on every segment, clear of holes
  - {type: 0, angle_deg: 40.0, height_mm: -6.0, shape: bar}
  - {type: 1, angle_deg: 120.0, height_mm: 5.0, shape: dot}
  - {type: 2, angle_deg: 180.0, height_mm: -1.0, shape: ring}
  - {type: 3, angle_deg: 230.0, height_mm: 7.0, shape: l}
  - {type: 4, angle_deg: 320.0, height_mm: 2.0, shape: cross}
marker_size_mm: [3.0, 1.0, 0.5]   # chosen
stent_wire_diameter_mm: 0.4       # chosen
