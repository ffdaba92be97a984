# The master-slave active surface (paper section 5; conventions: docs/mechanism.md).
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
layout_file: ""               # a saved layout (.json/.yaml/.csv, e.g. a real telescope's) instead of `layout`
ruze:                         # the paper's Table 1 (rotations count at the panel's equal-area radius)
  piston: 0.9890
  tip_tilt: 0.4894
  radial: 0.0156
  azimuth: 0.0143
  twist: 0.0007
  wavelength: 0.003           # [m] of the Ruze efficiency (100 GHz)
model:
  node_normal_weight: 10000.0  # node stiffness along the normal / in its plane (swaying arm releases in-plane)
  regularisation: 1.0e-9      # relative Tikhonov term, numerical safety only
  limit_iterations: 4         # re-fits after clamping masters beyond their hexapod limits
  gravity_table: surface_gravity_synthetic.yaml   # SYNTHETIC, see the file; '' for none
  zernike_radius: 0.0         # [m], 0 = D/2
manager:
  position_tolerance: 5.0e-6  # [m] reached when the reported pose is this close to the command
  angle_tolerance: 2.0e-5     # [rad]
  status_timeout: 1.5         # [s] without pose or status: the master is lost (sectors report every 0.5 s)
  publish_period: 0.5         # [s] surface state and /diagnostics
  frame_id: hexapod_base      # frame of every pose_cmd (absolute platform pose in the base)
  refit_on_fault: true        # re-fit the healthy masters around a faulted/lost one
  resend_period: 1.0          # [s] re-send a command neither reached nor reported as the master's target
  rejoin_period: 1.0          # [s] masters coming back join together, once none has come back for this long
