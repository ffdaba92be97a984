# SYNTHETIC gravity deformation table -- NOT measured or computed from any real telescope.
# It only has a plausible shape: zero at the rigging elevation 45 deg, and each Zernike
# coefficient a_j (cos el - cos 45) + b_j (sin el - sin 45) with (a_j, b_j) [um] =
#   Z4 defocus (180, 60), Z6 astigmatism 0 deg (140, 50), Z8 coma along the elevation axis (70, 35),
#   Z11 spherical (30, 10); Z5, Z7 zero by the dish's left-right symmetry.
# Replace it with a finite-element or holography table of a real dish (same keys).
kind: zernike               # zernike (coefficients below) or panel_rigid (csv: elevation_deg,panel,piston,tip,tilt,radial,azimuth,twist)
synthetic: true
units: m                    # Noll-ordered, RMS-normalised, deviation along the surface normal
noll: [4, 5, 6, 7, 8, 11]
elevations_deg: [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0]
coefficients:               # one row per elevation, one column per Noll index
  - [1.0294e-05, 0.0, 5.65e-06, 0.0, -4.246e-06, 1.716e-06]
  - [1.7979e-05, 0.0, 1.2205e-05, 0.0, 7.68e-07, 2.996e-06]
  - [1.996e-05, 0.0, 1.4308e-05, 0.0, 3.503e-06, 3.327e-06]
  - [1.6179e-05, 0.0, 1.1893e-05, 0.0, 3.876e-06, 2.696e-06]
  - [6.75e-06, 0.0, 5.035e-06, 0.0, 1.874e-06, 1.125e-06]
  - [-8.041e-06, 0.0, -6.058e-06, 0.0, -2.44e-06, -1.34e-06]
  - [-2.7744e-05, 0.0, -2.1049e-05, 0.0, -8.935e-06, -4.624e-06]
  - [-5.176e-05, 0.0, -3.9483e-05, 0.0, -1.7416e-05, -8.627e-06]
  - [-7.936e-05, 0.0, -6.0799e-05, 0.0, -2.7623e-05, -1.3227e-05]
  - [-0.000109706, 0.0, -8.435e-05, 0.0, -3.9246e-05, -1.8284e-05]
