"""Kinematics of the 3-CPS/RPPS hexapod (mechanism.md), vectorised over N poses, no ROS import.

Poses are (x, y, z, roll, pitch, yaw) [m, rad] of the platform frame in the base frame, actuator
vectors q = (v1, v2, v3, h1, h2, h3) [m]. Every function takes one vector (6,) or a batch (N, 6)
and returns the same form; the single case is the batch case with N = 1.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from hexapod_ros.arrays import as_batch, unbatch
from hexapod_ros.errors import ForwardKinematicsError, InputError
from hexapod_ros.kinematics import arm_angles
from hexapod_ros.kinematics import assembly_modes as _modes
from hexapod_ros.kinematics.geometry import HexapodConfig, HexapodGeometry
from hexapod_ros.kinematics.limits import LimitChecker, Violation
from hexapod_ros.kinematics.platform_pose import pose_from_points
from hexapod_ros.kinematics.steps import StepConverter

#: IK round-trip tolerance [m] for accepting a forward solution or an assembly mode.
VERIFY_TOLERANCE = 1e-10


@dataclass
class ForwardSolution:
    """Forward kinematics of a batch: poses (N,6) (NaN where not ok), ok (N,), reasons (N,)
    ('' where ok), residual (N,) [m] (IK round trip), singularity_ratio (N,) (Hadamard ratio of
    the arm-angle constraint Jacobian in [0, 1]; 0 is singular)."""

    poses: np.ndarray
    ok: np.ndarray
    reasons: list[str]
    residual: np.ndarray
    singularity_ratio: np.ndarray


class Hexapod:
    """One hexapod: geometry, limits, steps, and its kinematics."""

    def __init__(self, config: HexapodConfig | None = None):
        self.config = config or HexapodConfig()
        self.geometry = HexapodGeometry.derive(self.config.geometry)
        self.limits = LimitChecker(self.geometry, self.config.limits)
        self.steps = StepConverter(self.geometry.home_lengths, self.config.step)
        g = self.geometry
        # flat copies for the hot inverse path
        self._px, self._py = g.platform_points[:, 0].copy(), g.platform_points[:, 1].copy()
        self._bx, self._by = g.base_points[:, 0].copy(), g.base_points[:, 1].copy()

    @classmethod
    def from_config(cls, path: str | Path | None = None) -> Hexapod:
        """Build from a YAML file (default: the packaged `config/hexapod.yaml`)."""
        return cls(HexapodConfig.from_yaml(path))

    # ----------------------------------------------------------------- conveniences
    @property
    def home_pose(self) -> np.ndarray:
        return self.geometry.home_pose

    @property
    def home_lengths(self) -> np.ndarray:
        return self.geometry.home_lengths.copy()

    @property
    def step(self) -> float:
        return self.config.step

    @property
    def strokes(self) -> np.ndarray:
        """(6,) allowed travel of each actuator around home [m] (the limits' stroke bounds)."""
        return self.limits.bounds[:6].copy()

    # ----------------------------------------------------------------- inverse
    def _joint_xyz(self, poses: np.ndarray):
        """(N,6) poses -> Sx, Sy, Sz (N,3 each): joint centres S_i = t + R p_i.

        R p_i is applied factor by factor (Rx, then Ry, then Rz) using p_i.z = 0, which takes
        fewer array operations than forming R; this is the hot path of every inverse call.
        """
        c = np.cos(poses[:, 3:])
        s = np.sin(poses[:, 3:])
        cr, cp, cy = c[:, 0:1], c[:, 1:2], c[:, 2:3]
        sr, sp, sy = s[:, 0:1], s[:, 1:2], s[:, 2:3]
        px, py = self._px, self._py
        # Rx p = (px, cr py, sr py); Ry (Rx p) = (X, Y, Z)
        x = cp * px + (sp * sr) * py
        y = cr * py
        z = (cp * sr) * py - sp * px
        # Rz (X, Y, Z) + t
        sx = poses[:, 0:1] + (cy * x - sy * y)
        sy_ = poses[:, 1:2] + (sy * x + cy * y)
        sz = poses[:, 2:3] + z
        return sx, sy_, sz

    def inverse(self, poses) -> np.ndarray:
        """(6,) or (N,6) poses [m, rad] -> actuator lengths q [m], same form (paper eq. 2-4)."""
        arr, single = as_batch(poses, 6, "poses")
        sx, sy, sz = self._joint_xyz(arr)
        out = np.concatenate([sz, np.hypot(sx - self._bx, sy - self._by)], axis=1)
        return out[0] if single else out

    def joint_centres(self, poses) -> np.ndarray:
        """(6,) or (N,6) poses -> (3,3) or (N,3,3) spherical joint centres S_i in base [m]."""
        arr, single = as_batch(poses, 6, "poses")
        out = np.stack(self._joint_xyz(arr), axis=-1)
        return unbatch(out, single)

    def arm_angles(self, poses) -> np.ndarray:
        """(6,) or (N,6) poses -> (3,) or (N,3) passive arm angles psi_i [rad]."""
        arr, single = as_batch(poses, 6, "poses")
        sx, sy, _ = self._joint_xyz(arr)
        return unbatch(np.arctan2(sy - self._by, sx - self._bx), single)

    # ----------------------------------------------------------------- limits
    def _lengths_and_deviations(self, arr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,6) poses -> actuator lengths (N,6) and (N,10) deviations: the limits need the lengths
        anyway, so a caller wanting both (a planned path) gets them from one pass."""
        sx, sy, sz = self._joint_xyz(arr)
        q = np.concatenate([sz, np.hypot(sx - self._bx, sy - self._by)], axis=1)
        psi = np.arctan2(sy - self._by, sx - self._bx)
        # platform tilt: angle between platform z and base z, cos = R22 = cos(pitch) cos(roll)
        tilt = np.arccos(np.clip(np.cos(arr[:, 3]) * np.cos(arr[:, 4]), -1.0, 1.0))
        return q, self.limits.deviations(q, psi, tilt)

    def deviations(self, poses) -> np.ndarray:
        """(N,6) poses -> (N,10) signed deviations from home of every limited quantity."""
        arr, _ = as_batch(poses, 6, "poses")
        return self._lengths_and_deviations(arr)[1]

    def limit_margins(self, poses) -> np.ndarray:
        """(6,) or (N,6) poses -> (10,) or (N,10) margins [m or rad], negative = violated."""
        arr, single = as_batch(poses, 6, "poses")
        return unbatch(self.limits.margins(self.deviations(arr)), single)

    def margins_and_lengths(self, poses) -> tuple[np.ndarray, np.ndarray]:
        """(N,6) poses -> (N,10) limit margins (`limit_margins`) and (N,6) actuator lengths
        (`inverse`), in one pass."""
        arr, _ = as_batch(poses, 6, "poses")
        q, deviations = self._lengths_and_deviations(arr)
        return self.limits.margins(deviations), q

    def within_limits(self, poses) -> np.ndarray:
        """(6,) or (N,6) poses -> bool or (N,) bool: every limit respected."""
        arr, single = as_batch(poses, 6, "poses")
        ok = (self.limits.margins(self.deviations(arr)) >= 0).all(axis=1)
        return bool(ok[0]) if single else ok

    def check(self, pose) -> list[Violation]:
        """One (6,) pose -> the violated limits, each naming the part, the limit and the excess."""
        arr, single = as_batch(pose, 6, "pose")
        if not single:
            raise InputError("check: expected one pose of shape (6,); use limit_margins for a batch")
        return self.limits.violations(self.deviations(arr)[0])

    # ----------------------------------------------------------------- Jacobian
    def jacobian(self, poses) -> np.ndarray:
        """(6,) or (N,6) poses -> (6,6) or (N,6,6) J = dq/dx [m/m, m/rad] (rows q, columns x)."""
        arr, single = as_batch(poses, 6, "poses")
        n = arr.shape[0]
        sx, sy, sz = self._joint_xyz(arr)
        s = np.stack([sx, sy, sz], axis=-1)  # (N,3,3)
        rp = s - arr[:, None, :3]  # R p_i
        cp, sp = np.cos(arr[:, 4]), np.sin(arr[:, 4])
        cy, sy_ = np.cos(arr[:, 5]), np.sin(arr[:, 5])
        # rotation axes in base for d/droll, d/dpitch, d/dyaw of R = Rz Ry Rx
        axes = np.stack(
            [
                np.stack([cy * cp, sy_ * cp, -sp], axis=-1),
                np.stack([-sy_, cy, np.zeros(n)], axis=-1),
                np.broadcast_to([0.0, 0.0, 1.0], (n, 3)),
            ],
            axis=1,
        )  # (N,3 axes,3)
        dsdrot = np.cross(axes[:, None, :, :], rp[:, :, None, :])  # (N,3 joints,3 axes,3)
        ds = np.zeros((n, 3, 6, 3))
        ds[:, :, 0, 0] = ds[:, :, 1, 1] = ds[:, :, 2, 2] = 1.0
        ds[:, :, 3:, :] = dsdrot
        jac = np.empty((n, 6, 6))
        jac[:, :3, :] = ds[:, :, :, 2]
        ax = s[..., 0] - self._bx
        ay = s[..., 1] - self._by
        hl = np.hypot(ax, ay)
        jac[:, 3:, :] = (ax[..., None] * ds[..., 0] + ay[..., None] * ds[..., 1]) / hl[..., None]
        return unbatch(jac, single)

    def conditioning(self, poses) -> np.ndarray:
        """(6,) or (N,6) poses -> condition number of J with rotations scaled by the platform
        radius (dimensionless; 1 is ideal, large means near a singularity)."""
        arr, single = as_batch(poses, 6, "poses")
        jac = self.jacobian(arr)
        jac[:, :, 3:] /= self.geometry.platform_radius
        sv = np.linalg.svd(jac, compute_uv=False)
        with np.errstate(divide="ignore"):
            cond = sv[:, 0] / sv[:, -1]
        return unbatch(cond, single)

    # ----------------------------------------------------------------- forward
    def _check_lengths(self, lengths) -> tuple[np.ndarray, bool]:
        arr, single = as_batch(lengths, 6, "actuator lengths")
        if (arr[:, 3:] <= 0).any():
            row = int(np.argwhere(arr[:, 3:] <= 0)[0][0])
            raise InputError(f"actuator lengths: arm lengths h must be > 0 m (row {row}: {arr[row, 3:]})")
        return arr, single

    def _guess_angles(self, guess, n: int) -> np.ndarray:
        if guess is None:
            return np.broadcast_to(self.geometry.home_arm_angles, (n, 3)).copy()
        g, _ = as_batch(guess, 6, "guess pose")
        if g.shape[0] not in (1, n):
            raise InputError(f"guess pose: expected 1 or {n} poses, got {g.shape[0]}")
        return np.broadcast_to(self.arm_angles(g), (n, 3)).copy()

    def forward_solve(self, lengths, guess=None) -> ForwardSolution:
        """Forward kinematics that reports instead of raising: every row has ok and a reason.

        lengths (6,) or (N,6) [m]; guess (6,) or (N,6) poses selecting the assembly mode (the one
        Newton's method reaches from it, home by default). Rows where Newton fails are retried
        over every assembly mode (the nearest to the guess is taken), so 'unreachable' is proven
        by the complete polynomial solution, not assumed.
        """
        arr, _ = self._check_lengths(lengths)
        n = arr.shape[0]
        init = self._guess_angles(guess, n)
        g = self.geometry
        sol = arm_angles.solve(g.base_points, g.side_lengths, arr, init)
        angles = sol.angles
        reasons = [""] * n
        failed = np.flatnonzero(~sol.converged)
        for i in failed:
            modes = _modes.solve_all(g.base_points, g.side_lengths, g.home_arm_angles, arr[i])
            if modes.shape[0] == 0:
                reasons[i] = "unreachable lengths: no real assembly of the platform exists"
                continue
            dist = np.abs(np.angle(np.exp(1j * (modes - init[i])))).max(axis=1)
            angles[i] = modes[int(np.argmin(dist))]
        points = arm_angles.joint_points(g.base_points, arr, angles)
        poses = pose_from_points(points, g.platform_points)
        residual = np.abs(self.inverse(poses) - arr).max(axis=1)
        # The forward singularity is where the constraint Jacobian of the arm angles loses rank;
        # its Hadamard ratio is cheap (no SVD per row, unlike conditioning()).
        ratio = arm_angles.hadamard_ratio(g.base_points, arr, angles)
        unreachable = np.array([bool(r) for r in reasons])
        not_converged = ~unreachable & ~(residual <= VERIFY_TOLERANCE)
        singular = ~unreachable & ~not_converged & ~(ratio >= arm_angles.SINGULAR_RATIO)
        for i in np.flatnonzero(not_converged):
            reasons[i] = f"not converged: inverse-kinematics residual {residual[i]:.3e} m"
        for i in np.flatnonzero(singular):
            reasons[i] = f"singular or ill-conditioned configuration (Jacobian Hadamard ratio {ratio[i]:.3e})"
        ok = ~(unreachable | not_converged | singular)
        poses[~ok] = np.nan
        return ForwardSolution(poses, ok, reasons, residual, ratio)

    def forward(self, lengths, guess=None) -> np.ndarray:
        """(6,) or (N,6) lengths [m] -> poses [m, rad], the assembly mode nearest `guess`.

        Converged to 1e-12 m / 1e-12 rad. Raises ForwardKinematicsError naming every row that did
        not converge, is singular or ill-conditioned, or has no solution; never returns NaN.
        """
        arr, single = self._check_lengths(lengths)
        sol = self.forward_solve(arr, guess)
        if not sol.ok.all():
            bad = np.flatnonzero(~sol.ok)
            raise ForwardKinematicsError(bad.tolist(), [sol.reasons[i] for i in bad])
        return unbatch(sol.poses, single)

    def assembly_modes(self, lengths) -> np.ndarray:
        """One (6,) length vector [m] -> (M,6) poses of every real assembly mode, each verified
        by the inverse kinematics; M = 0 when the lengths are unreachable."""
        arr, single = self._check_lengths(lengths)
        if not single:
            raise InputError("assembly_modes: expected one length vector of shape (6,)")
        g = self.geometry
        modes = _modes.solve_all(g.base_points, g.side_lengths, g.home_arm_angles, arr[0])
        if modes.shape[0] == 0:
            return np.zeros((0, 6))
        batch = np.broadcast_to(arr, (modes.shape[0], 6))
        points = arm_angles.joint_points(g.base_points, np.ascontiguousarray(batch), modes)
        poses = pose_from_points(points, g.platform_points)
        good = np.abs(self.inverse(poses) - arr).max(axis=1) < VERIFY_TOLERANCE
        return poses[good]

    # ----------------------------------------------------------------- linear approximation
    #: pose step [m or rad] used to fill M through the inverse kinematics
    LINEAR_STEP = 1e-6

    @cached_property
    def linear_matrix(self) -> np.ndarray:
        """(6,6) M of paper eq. 5: column k = (IK(home + d e_k) - IK(home - d e_k)) / 2d."""
        d = self.LINEAR_STEP
        plus = self.home_pose + d * np.eye(6)
        minus = self.home_pose - d * np.eye(6)
        return ((self.inverse(plus) - self.inverse(minus)) / (2 * d)).T

    @cached_property
    def _linear_inverse(self) -> np.ndarray:
        return np.linalg.inv(self.linear_matrix)

    def forward_linear(self, lengths, iterations: int = 1) -> np.ndarray:
        """The paper's linear approximation (eq. 6): x = home + M^-1 (q - q0), then iterated as
        x <- x + M^-1 (q - IK(x)) (the fixed-matrix chord method). (6,) or (N,6) -> same form."""
        if not isinstance(iterations, (int, np.integer)) or iterations < 1:
            raise InputError(f"iterations must be an integer >= 1, got {iterations!r}")
        arr, single = self._check_lengths(lengths)
        x = np.broadcast_to(self.home_pose, arr.shape).copy()
        q = np.broadcast_to(self.geometry.home_lengths, arr.shape)
        for _ in range(iterations):
            x = x + (arr - q) @ self._linear_inverse.T
            q = self.inverse(x)
        return unbatch(x, single)

    # ----------------------------------------------------------------- steps
    def to_steps(self, lengths) -> np.ndarray:
        """Lengths [m] -> int64 step counters (nearest step, zero at home)."""
        return self.steps.to_steps(lengths)

    def from_steps(self, steps) -> np.ndarray:
        """Integer step counters -> lengths [m]."""
        return self.steps.to_lengths(steps)
