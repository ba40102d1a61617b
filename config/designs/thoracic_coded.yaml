# Shape-coded variant of thoracic.yaml (stent_instantiation.geometry.marker_shapes): the same
# geometry and marker positions, each marker type a distinct shape (type 0 the bar of
# marker_size_mm, 1 dot, 2 ring, 3 L, 4 cross; sizes: the shapes' defaults). Keep the
# rest identical to thoracic.yaml.
# Sized like the reference paper's thoracic graft S3 (Medtronic): 30 mm diameter, 179 mm
# height (§II-E). The paper gives only those two numbers; the rest is chosen.
name: thoracic_coded
description: Thoracic stent graft like the paper's S3 (30 mm diameter, 179 mm height), shape-coded markers (one shape per type)
segment_defaults:
  height_mm: 20               # chosen: eight 20 mm stents
  radius_distal_mm: 15.0
  radius_proximal_mm: 15.0
  sine_cycles: 5              # chosen
  vertices: 720               # chosen
segments: [{}, {}, {}, {}, {}, {}, {}, {}]
gaps_mm: 2.0                  # chosen: 8 x 20 + 7 x 2 + 2 + 3 = 179 mm
graft:
  distal_margin_mm: 2.0       # chosen: fabric below the first stent
  proximal_margin_mm: 3.0     # chosen: fabric above the last stent
markers:                      # chosen pattern, the same on every segment
  - {type: 0, angle_deg: 0.0, height_mm: -7.0, shape: bar}
  - {type: 1, angle_deg: 80.0, height_mm: 6.0, shape: dot}
  - {type: 2, angle_deg: 150.0, height_mm: -2.0, shape: ring}
  - {type: 3, angle_deg: 220.0, height_mm: 8.0, shape: l}
  - {type: 4, angle_deg: 290.0, height_mm: 1.0, shape: cross}
marker_size_mm: [3.0, 1.0, 0.5]   # chosen
stent_wire_diameter_mm: 0.45      # chosen
