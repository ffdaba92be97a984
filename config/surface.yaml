# The master-slave active surface (paper section 5; conventions: ../shared/docs/mechanism.md).
# SI units (m, s), angles in degrees where the key says _deg.
layout:
  pattern: hexagonal          # hexagonal (paper's 30 m example) or triangular
  diameter: 30.0              # D [m]
  focal_length: 10.5          # f [m]; the paper gives none, f/D = 0.35 is the project's choice
  # pitch 1.22 m, 2 m hole, panel-centred, drop: exactly the paper's 438 / 162 / 276
  panel_pitch: 1.22           # centre-to-centre distance of neighbouring hexagons [m]
  gap: 0.005                  # clearance between panel edges [m]
  central_hole_diameter: 2.0  # no panel inside this circle (feed blockage) [m]
  lattice_origin: panel       # a panel centre on the axis (panel) or a tiling corner (vertex)
  edge_policy: drop           # rim slaves short of three masters are left out (drop) or become masters (promote)
  hexapod_home_height: 0.250  # base origin below the panel along its normal = the hexapod's h0 [m]
