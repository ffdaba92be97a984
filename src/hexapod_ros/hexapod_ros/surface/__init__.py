"""The master-slave active surface (paper section 5): layout and model, pure core (no rclpy).

`layout` places panels on the paraboloid and chooses the masters; `model` turns deformations and
corrections into master poses, slave poses, rigid errors, Ruze-weighted RMS and efficiency.
"""
