# Shape-coded variant of iliac.yaml (stent_instantiation.geometry.marker_shapes): the same
# geometry and marker positions, each marker type a distinct shape (type 0 the bar of
# marker_size_mm, 1 dot, 2 ring, 3 L, 4 cross; sizes: the shapes' defaults). Keep the
# rest identical to iliac.yaml.
# Sized like the reference paper's iliac graft S1 (Cook Medical): 6-10 mm diameter,
# 90 mm height (§II-E). The paper gives only those numbers; the rest is chosen.
name: iliac_coded
description: Tapered iliac limb like the paper's S1 (6-10 mm diameter, 90 mm height), shape-coded markers (one shape per type)
segment_defaults:
  height_mm: 12               # chosen: six 12 mm stents
  sine_cycles: 4              # chosen: fewer apices on a small-diameter stent
  vertices: 360               # chosen
# Graft radius given explicitly: a linear taper from 3 mm (distal) to 5 mm (proximal).
# Each stent's r_n, r_x are the taper at its edges (r(z) = 3 + z / 45).
graft:
  radius_mm: [[0.0, 3.0], [90.0, 5.0]]
segments:
  - {radius_distal_mm: 3.0000, radius_proximal_mm: 3.2667}
  - {radius_distal_mm: 3.3467, radius_proximal_mm: 3.6133}
  - {radius_distal_mm: 3.6933, radius_proximal_mm: 3.9600}
  - {radius_distal_mm: 4.0400, radius_proximal_mm: 4.3067}
  - {radius_distal_mm: 4.3867, radius_proximal_mm: 4.6533}
  - {radius_distal_mm: 4.7333, radius_proximal_mm: 5.0000}
gaps_mm: 3.6                  # chosen: 6 x 12 + 5 x 3.6 = 90 mm
markers:                      # chosen pattern, the same on every segment: heights
  # alternate up and down around the circumference so that, even on this small radius,
  # the markers stay >= 2 mm (RMS) from their best-fit plane, as RPnP needs.
  - {type: 0, angle_deg: 0.0, height_mm: -5.5, shape: bar}
  - {type: 1, angle_deg: 75.0, height_mm: 5.0, shape: dot}
  - {type: 2, angle_deg: 160.0, height_mm: -5.0, shape: ring}
  - {type: 3, angle_deg: 215.0, height_mm: 5.5, shape: l}
  - {type: 4, angle_deg: 290.0, height_mm: -1.0, shape: cross}
marker_size_mm: [2.0, 1.0, 0.4]   # chosen: smaller markers on a small graft
stent_wire_diameter_mm: 0.3       # chosen
