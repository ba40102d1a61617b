# The example stent graft of the reference paper's Fig. 3c (Zhou et al., §II-A):
# six stents, r_n = 11.5 mm and r_x = 15 mm, h' = 17, 13, 13, 16, 21, 25 mm from the
# bottom, two fenestrations and one scallop.
# Values the paper does not give are our choices (plausible for a Cook-style fenestrated
# main body) and are marked "chosen".
name: paper_fig3c
description: Reference paper Fig. 3c example (six stents, two fenestrations, one scallop)
segment_defaults:
  radius_distal_mm: 11.5      # paper: r_n
  radius_proximal_mm: 15.0    # paper: r_x
  sine_cycles: 5              # chosen: 5 apices per edge, as on Z-stents of this size
  vertices: 720               # chosen: N_v, smooth enough for 0.5 deg wire steps
segments:                     # distal (bottom) to proximal (top); h' from the paper
  - {height_mm: 17}
  - {height_mm: 13}
  - {height_mm: 13}
  - {height_mm: 16}
  - {height_mm: 21}
  - {height_mm: 25}
gaps_mm: 4.0                  # chosen: 4 mm of fabric between neighbouring stents
# graft radius: omitted, so it follows the stents (r_n..r_x over each segment, linear
# across the gaps), as in the paper's model.
fenestrations:                # chosen positions and sizes (renal-like)
  - {name: fenestration_right, angle_deg: 100.0, center_height_mm: 85.0, diameter_mm: 6.0}
  - {name: fenestration_left, angle_deg: 255.0, center_height_mm: 80.0, diameter_mm: 8.0}
scallops:                     # chosen (SMA-like), cut from the proximal edge
  - {name: scallop_anterior, angle_deg: 0.0, width_mm: 10.0, depth_mm: 10.0}
# Marker pattern (chosen), the same on every segment (paper Fig. 3d): angle around the
# axis and height from the segment centre; five non-coplanar positions, clear of holes.
markers:
  - {type: 0, angle_deg: 30.0, height_mm: -5.0}
  - {type: 1, angle_deg: 70.0, height_mm: 4.0}
  - {type: 2, angle_deg: 150.0, height_mm: -2.0}
  - {type: 3, angle_deg: 210.0, height_mm: 5.5}
  - {type: 4, angle_deg: 300.0, height_mm: 0.5}
marker_size_mm: [3.0, 1.0, 0.5]   # chosen: ~3 mm markers as in the paper (§IV)
stent_wire_diameter_mm: 0.4       # chosen
