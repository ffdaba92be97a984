"""The pure part of the pose_cmd -> first step frame path, warm and cold, printed as JSON:

    .venv/bin/python benchmarks/bench_pose_path.py [--moves 200] [--pause 0.3]

One hexapod, no ROS and no I/O: the message's target (`target_from_message`), the plan with
every sample checked (`plan_moves`), the first sample and its JointState, the driver core's
checks, step conversion and encoding (`command_lengths`), the SLCAN lines (`format_frames`).
Each piece is timed with perf_counter, p50 and p99 over the moves in microseconds:
* `warm`: the moves back to back, what a loop of the same code costs;
* `cold`: a pause between the moves (`--pause`, 0.3 s as in bench_pose_command.py), as a
  pose_cmd comes a few times a second: the same code then runs ~2x slower (caches and branch
  predictors refilled), and that is what a bringup sees.
bench_pose_command.py measures the whole path in the real processes; this one says which piece
costs what, and is steady enough to compare two versions of one piece.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped

from hexapod_msgs_py.conversions import joint_state_to_lengths, lengths_to_joint_state, pose_msg_values
from hexapod_ros.driver.config import DriverConfig
from hexapod_ros.driver.core import BusDriverCore
from hexapod_ros.kinematics import Hexapod
from hexapod_ros.motion.pose_commander import PoseCommandConfig, PoseCommander, plan_moves, target_from_message
from hexapod_ros.protocol import AxisState, StepperCodec
from hexapod_ros.protocol.slcan import format_frames

PIECES = ("target_from_message", "plan_moves", "first_sample_and_joint_state", "command_lengths", "format_frames")


class OneHexapodPath:
    """A commander and a driver core, both ready, at home."""

    def __init__(self) -> None:
        self.hexapod = Hexapod()
        self.config = PoseCommandConfig()
        self.codec = StepperCodec()
        self.core = BusDriverCore(DriverConfig(), self.hexapod.steps, self.hexapod.strokes)
        self.core.opened(0.0)
        self.core.on_frames(self.codec.decode_frames(self.codec.encode_heartbeats(1, np.arange(6), 0, 1, 0)), 0.0)
        self._statuses([0] * 6, 0.0)
        self.core.activate(0.0)
        self._statuses([0] * 6, 0.01)
        self.commander = PoseCommander(self.hexapod, self.config)
        self.commander.driver_changed("ready", True, "", False)
        self._at(self.hexapod.home_pose, 0.0)
        self.msg = PoseStamped()
        self.msg.header.frame_id = self.hexapod.config.frames.home
        self.msg.pose.orientation.w = 1.0

    def _statuses(self, steps, now: float) -> None:
        frames = self.codec.encode_axis_statuses(1, np.arange(6), list(steps), int(AxisState.IDLE), True, True,
                                                 False, False, 0, int(self.core.sequence[0]), 0)
        self.core.on_frames(self.codec.decode_frames(frames), now)

    def _at(self, pose, now: float) -> None:
        self.commander.measured(self.hexapod.inverse(pose), now)
        self.commander.accept_estimate(np.asarray(pose, dtype=float))

    def move(self, k: int, now: float) -> list[float]:
        """One move of 0.2 or 0.4 mm up from home, timed piece by piece; then settled there."""
        c = self.commander
        c.measured(c.last_lengths, now - 0.005)  # a status round just before, as on the bus
        self.msg.pose.position.z = 0.0002 * ((k % 2) + 1)
        t = [time.perf_counter()]
        position, quaternion = pose_msg_values(self.msg.pose)
        target = target_from_message(self.hexapod, position, quaternion, self.msg.header.frame_id,
                                     self.config.quaternion_norm_tolerance)
        c.admit()
        t.append(time.perf_counter())
        move = plan_moves([(c, target)], now)[0]
        t.append(time.perf_counter())
        leg_cmd = lengths_to_joint_state(c.tick(now), Time())
        t.append(time.perf_counter())
        outcome = self.core.command_lengths(0, joint_state_to_lengths(leg_cmd), 0.0, now)
        t.append(time.perf_counter())
        format_frames(outcome.frames)
        t.append(time.perf_counter())
        if not (outcome.ok and move.duration > 0):
            raise RuntimeError(f"move {k} not accepted: {outcome.message}")
        c.stop(now)  # settled at the target: the commander measured there, the axes at their targets
        self._at(target, now)
        self._statuses(self.core.target[0].tolist(), now)
        c.driver_changed("ready", True, "", False)
        return np.diff(t).tolist()


def run(path: OneHexapodPath, moves: int, pause: float, start: float) -> dict:
    rows = []
    for k in range(moves):
        rows.append(path.move(k, start + k))
        if pause:
            time.sleep(pause)
    us = np.array(rows[5:]) * 1e6  # the first few warm the code up
    out = {name: {"p50": round(float(np.percentile(us[:, i], 50)), 1), "p99": round(float(np.percentile(us[:, i], 99)), 1)}
           for i, name in enumerate(PIECES)}
    total = us.sum(axis=1)
    out["total"] = {"p50": round(float(np.percentile(total, 50)), 1), "p99": round(float(np.percentile(total, 99)), 1)}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--moves", type=int, default=200)
    parser.add_argument("--pause", type=float, default=0.3, help="[s] between the cold moves")
    args = parser.parse_args()
    if args.moves < 10 or args.pause < 0:
        parser.error("--moves must be >= 10 and --pause >= 0")
    path = OneHexapodPath()
    print(json.dumps({"unit": "us", "warm": run(path, args.moves, 0.0, 100.0),
                      "cold": run(path, max(10, args.moves // 3), args.pause, 10_000.0),
                      "pause_s": args.pause}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
