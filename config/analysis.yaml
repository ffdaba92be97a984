# `hexapod-ros analyze`: the integrated-modelling report (paper sections 2-6; docs/analysis.md).
# SI units (m, rad, kg, N, Pa, Hz), except keys ending in _deg (degrees).
seed: 20100907               # every random draw of the report derives from this
hexapod_config: null         # path of a hexapod YAML; null = the packaged config/hexapod.yaml
inverse:                     # section 2; the paper's ranges of section 3.4.1 also bound sections 1, 3, 5, 6
  samples_per_scan: 85
  translation_xy: [-0.020, 0.020]
  translation_z: [-0.010, 0.011]
  rotation_deg: [-2.86, 2.86]
  random_poses: 5000         # poses of the box where the Jacobian's zeros are checked
forward:                     # section 3
  random_poses: 20000
  max_iterations: 12         # chord iterations of the linear approximation studied
  assembly_mode_poses: 150   # poses of the box solved completely (degree-16 polynomial)
  assembly_mode_stroke_samples: 150  # length vectors uniform over the full strokes, solved completely
linearity:                   # section 4
  stroke: [0.0, 0.011]       # [m] from home, each actuator alone
  samples: 111
error:                       # section 5
  samples: 200000            # Monte Carlo samples of actuator errors at home
  actuator_error: 5.0e-6     # [m] half-width of the uniform error of every actuator
  quantisation_samples: 100000  # random poses of the box rounded to whole steps
  spot_points: 4000          # points drawn per spot diagram
workspace:                   # section 6
  grid: 121
  translation_span: 0.040    # [m] half-width of the translation slices
  rotation_span_deg: 12.0
  random_poses: 20000
modal:                       # section 7: beam FE model; the prototype's sections are not published
  modes: 4
  elements_per_member: 6
  materials:
    steel: {youngs_modulus: 2.10e+11, shear_modulus: 8.1e+10, density: 7850.0}
    aluminium: {youngs_modulus: 7.0e+10, shear_modulus: 2.6e+10, density: 2700.0}
  vertical_actuator:         # housing tube; the screw-nut train sets the axial stiffness
    material: steel
    outer_diameter: 0.030
    wall_thickness: 0.003
    axial_stiffness: 2.0e+7   # [N/m] whole member
  horizontal_actuator:
    material: steel
    outer_diameter: 0.016
    wall_thickness: 0.002
    axial_stiffness: 1.0e+7
  platform:                  # the platform plate as a triangle of beams with three spokes
    material: aluminium
    outer_diameter: 0.040
    wall_thickness: 0.004
  platform_mass: 3.0         # [kg] panel or mirror, at the platform centre
  platform_rotary_inertia: [0.03, 0.03, 0.06]  # [kg m^2] about x, y, z
  arm_root_mass: 0.4         # [kg] horizontal actuator's motor at each cylindrical pair
  joint_mass: 0.05           # [kg] each spherical joint
  mode_shape_scale: 0.05     # [m] largest displacement drawn
surface:                     # section 8
  wavelength: 0.003          # [m] (100 GHz)
  panel_errors: [10.0e-6, 25.0e-6, 50.0e-6, 100.0e-6, 200.0e-6, 500.0e-6]
cable_mesh:                  # section 9
  rings: 3                   # 54 panels on 37 nodes
  side_length: 0.300
  normal_amplitude: 0.015
  in_plane_amplitude: 0.0003
  swaying_arm_length: 0.030
  panel_youngs_modulus: 7.0e+10
  trials: 200
