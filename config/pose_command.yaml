# Pose-command node: motion limits and validation (SI units: m, rad, s).
# A move is done when every actuator reports its target's step (the driver's 2 um step is the tolerance).
control_rate_hz: 50.0            # leg_cmd stream rate while moving
max_linear_speed: 0.005          # [m/s] of the platform origin
max_angular_speed: 0.02          # [rad/s] of the roll-pitch-yaw vector
max_linear_acceleration: 0.02    # [m/s^2]
max_angular_acceleration: 0.08   # [rad/s^2]
quaternion_norm_tolerance: 0.01  # |norm - 1| above this is rejected; below, normalised
settle_timeout: 3.0              # [s] after the last sample, to reach the target before FAULT
driver_timeout: 1.0              # [s] without joint_states while moving -> FAULT (the driver's own watchdog acts first)
status_period: 1.0               # [s] status and /diagnostics republished at least this often
