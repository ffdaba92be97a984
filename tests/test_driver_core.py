"""The driver's pure logic over every hexapod of a bus: metres -> steps (sign, zero offset,
backlash), validation of commands, acknowledgement and resend, watchdog, heartbeat, fault latch
and recovery, each hexapod on its own."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hexapod_msgs_py.names import DriverState
from hexapod_ros.config_loading import ConfigError, load_section
from hexapod_ros.driver.config import AxesConfig, DriverConfig, HexapodEntry, config_from_flat, flatten
from hexapod_ros.driver.core import ERROR, OK, STALE, WARN, BusDriverCore
from hexapod_ros.kinematics.steps import StepConverter, StepMapping
from hexapod_ros.protocol import AxisState, Fault, Function, StepperCodec, parse_id
from hexapod_ros.protocol.frames import FrameArray

H0, L0, STEP = 0.25, 0.15, 2e-6
HOME = np.array([H0] * 3 + [L0] * 3)
STROKES = [0.025] * 3 + [0.030] * 3
CONVERTER = StepConverter(HOME, STEP)
codec = StepperCodec()


def make_core(hexapods=(), **changes) -> BusDriverCore:
    config = dataclasses.replace(DriverConfig(), hexapods=tuple(hexapods), **changes)
    return BusDriverCore(config, CONVERTER, STROKES)


def feed(core, frames: FrameArray, now):
    return core.on_frames(codec.decode_frames(frames), now)


def feed_status(core, now, steps=(0,) * 6, state=AxisState.IDLE, homed=True, faults=0, seq=None, index=0,
                faulted_axes=(0,)):
    echo = int(core.sequence[index]) if seq is None else seq
    fault = np.zeros(6, dtype=np.int64)
    fault[list(faulted_axes)] = int(faults)
    frames = codec.encode_axis_statuses(int(core.ids[index]), np.arange(6), list(steps), int(state), homed, True,
                                        False, False, fault, echo, 0)
    return feed(core, frames, now)


def feed_heartbeat(core, now, boot=0, index=0):
    return feed(core, codec.encode_heartbeats(int(core.ids[index]), np.arange(6), boot, 1, 0), now)


def ready_core(hexapods=(), **changes) -> BusDriverCore:
    core = make_core(hexapods, **changes)
    core.opened(0.0)
    for i in range(core.n):
        feed_heartbeat(core, 0.0, index=i)
        feed_status(core, 0.0, index=i)
    frames = core.activate(0.0)
    assert len(frames) == 6 * core.n
    for i in range(core.n):
        feed_status(core, 0.01, index=i)
    return core


def decoded(frames: FrameArray):
    return codec.decode_frames(frames)


def targets(frames: FrameArray):
    return decoded(frames).commands["target_steps"].tolist()


def functions(frames: FrameArray):
    return [parse_id(int(i)).function for i in frames.ids]


def test_step_mapping_sign_offset_formula():
    signs = [1, -1, 1, -1, 1, 1]
    offsets = [0.0, 1e-4, -3e-5, 0.0, 2e-6, 0.0]
    mapping = StepMapping(CONVERTER, STROKES, [signs], [offsets], [[0.0] * 6])
    q = HOME + np.array([0.001, -0.0023456, 0.0101, 0.02, -0.0000011, 0.0])
    expected = [s * round((qk - q0 - off) / STEP) for s, qk, q0, off in zip(signs, q, HOME, offsets)]
    assert mapping.to_steps(0, q).tolist() == expected
    back = mapping.lengths_of(0, expected)
    assert np.max(np.abs(back - q)) <= STEP / 2 + 1e-15


def test_backlash_overtravels_half_the_lash_in_the_direction_of_motion():
    lash = 8e-6  # 4 steps; the motor overtravels 2 steps (no rounding ties)
    mapping = StepMapping(CONVERTER, STROKES, [[1] * 6], [[0.0] * 6], [[lash] * 6])
    mapping.hold(0, [0] * 6)
    up = HOME + 100 * STEP
    assert mapping.to_steps(0, up).tolist() == [100 + 2] * 6
    down = HOME + 40 * STEP
    assert mapping.to_steps(0, down).tolist() == [40 - 2] * 6
    # the measured length removes the compensation of the current direction
    assert np.allclose(mapping.lengths_of(0, [38] * 6), HOME + 40 * STEP)
    assert mapping.to_steps(0, down).tolist() == [38] * 6  # same target: direction kept


def test_the_driver_mapping_without_calibration_is_the_mechanisms_counters():
    mapping = StepMapping(CONVERTER, STROKES, [[1] * 6], [[0.0] * 6], [[0.0] * 6])
    q = HOME + np.array([1.3e-3, -7.1e-4, 0.0, 2.2e-2, -1e-6, 3.3e-6])
    assert mapping.to_steps(0, q).tolist() == CONVERTER.to_steps(q).tolist()


def test_problems_name_non_finite_and_out_of_stroke():
    mapping = StepMapping(CONVERTER, STROKES, [[1] * 6], [[0.0] * 6], [[0.0] * 6])
    assert "non-finite" in mapping.problems(np.array([math.nan, H0, H0, L0, L0, L0]))[0]
    assert "non-finite" in mapping.problems(np.array([H0, H0, math.inf, L0, L0, L0]))[0]
    problems = mapping.problems(np.array([H0 + 0.0251, H0, H0, L0, L0, L0 - 0.031]))
    assert len(problems) == 2 and problems[0].startswith("v1") and problems[1].startswith("h3")
    assert mapping.problems(HOME + np.array([0.025, -0.025, 0, 0.03, -0.03, 0])) == []


def test_config_validation_and_flat_round_trip():
    config = DriverConfig()
    assert config_from_flat(flatten(config)) == config
    with pytest.raises(ConfigError):
        load_section(AxesConfig, {"sign": [1, 1, 2, 1, 1, 1]})
    with pytest.raises(ConfigError):
        config_from_flat({**flatten(config), "hexapod_id": 32})
    with pytest.raises(ConfigError):
        config_from_flat({**flatten(config), "watchdog_timeout": -1.0})
    with pytest.raises(ConfigError, match="distinct"):
        config_from_flat(flatten(config), (HexapodEntry(1, "/a"), HexapodEntry(1, "/b")))
    with pytest.raises(ConfigError, match="namespace of their own"):
        config_from_flat(flatten(config), (HexapodEntry(1, ""), HexapodEntry(2, "")))
    assert DriverConfig.from_yaml().transport.sleep_after_open == 0.0


def test_commands_refused_while_inactive_and_accepted_when_ready():
    core = make_core(accept_unstamped=True)
    core.opened(0.0)
    feed_heartbeat(core, 0.0)
    feed_status(core, 0.0)
    refused = core.command_lengths(0, HOME, None, 0.0)
    assert not refused.ok and len(refused.frames) == 0 and "not active" in refused.message
    core.activate(0.0)
    q = HOME + np.array([1e-3, 0, -1e-3, 1.5e-3, 0, 0])
    accepted = core.command_lengths(0, q, 0.01, 0.02)
    assert accepted.ok and targets(accepted.frames) == [round((a - b) / STEP) for a, b in zip(q, HOME)]
    ids = [parse_id(int(i)) for i in accepted.frames.ids]
    assert [(i.function, i.hexapod, i.axis) for i in ids] == [(Function.AXIS_COMMAND, 1, a) for a in range(6)]
    assert set(decoded(accepted.frames).commands["speed_limit"].tolist()) == {math.floor(0.02 / STEP)}


@pytest.mark.parametrize("age, word", [(0.6, "stale"), (-0.6, "future"), (None, "zero stamp")])
def test_stamps_outside_the_tolerance_are_refused(age, word):
    core = ready_core(stamp_tolerance=0.5)
    outcome = core.command_lengths(0, HOME, age, 0.1)
    assert not outcome.ok and len(outcome.frames) == 0 and word in outcome.message
    assert core.stats.commands_rejected == 1 and core.last_rejection[0] == outcome.message


def test_a_target_far_from_where_the_axes_stand_is_refused():
    """A move must start from where the actuators are: no leg_cmd jumps the axes (the re-enable
    jump of 5 mm at the axes' own speed)."""
    core = ready_core(max_target_jump=0.002)
    far = HOME + np.array([0.005, 0, 0, 0, 0, 0])
    outcome = core.command_lengths(0, far, 0.0, 0.1)
    assert not outcome.ok and "v1 target +5.000 mm from where it stands" in outcome.message
    assert core.command_lengths(0, HOME + 1e-3, 0.0, 0.1).ok


def test_unacknowledged_command_is_resent_then_faults():
    core = ready_core(ack_timeout=0.1, max_retries=3)
    outcome = core.command_lengths(0, HOME + 1e-4, 0.0, 0.1)
    sent = outcome.frames
    assert len(core.tick(0.15)) == 0
    resent = core.tick(0.21)
    assert np.array_equal(resent.data, sent.data)  # same frames, same sequence
    # keep statuses and heartbeats fresh, but never echo the new sequence
    feed_status(core, 0.25, seq=0)
    feed_heartbeat(core, 0.25)
    assert len(core.tick(0.32)) == 6 and core.stats.retries == 12
    assert core.mode[0] == DriverState.READY
    feed_status(core, 0.38, seq=0)
    feed_heartbeat(core, 0.38)
    frames = core.tick(0.41)  # 0.31 s after the command: ack_timeout x max_retries = 0.3 s
    assert core.mode[0] == DriverState.FAULT
    assert core.fault_reasons[0][0].startswith("v1: no command acknowledged for 0.31 s")
    assert functions(frames) == [Function.EMERGENCY_STOP]


def test_an_axis_that_acknowledges_none_of_a_stream_faults_after_ack_timeout_times_retries():
    """New commands arriving at 50 Hz must not reset the acknowledgement deadline: a controller
    that drops every command is faulted ack_timeout x max_retries after the first one."""
    core = ready_core(ack_timeout=0.2, max_retries=3, watchdog_timeout=5.0, heartbeat_timeout=5.0)
    t = 0.1
    first = None
    while core.mode[0] == DriverState.READY and t < 3.0:
        outcome = core.command_lengths(0, HOME + 1e-6 * (t * 50), 0.0, t)
        assert outcome.ok
        first = t if first is None else first
        feed_status(core, t + 0.005, seq=int(core.sequence[0]) - 1 if t == first else 0)  # echoes never our commands
        feed_heartbeat(core, t + 0.005)
        core.tick(t + 0.01)
        t += 0.02
    assert core.mode[0] == DriverState.FAULT
    assert t - first <= 0.2 * 3 + 0.05, t - first
    assert "no command acknowledged" in core.fault_reasons[0][0]


def test_a_controller_that_echoes_the_previous_command_of_a_stream_is_not_faulted():
    """Statuses of a stream often echo the command before the newest (it crossed on the bus):
    acknowledged all the same."""
    core = ready_core(ack_timeout=0.2, max_retries=3, watchdog_timeout=5.0, heartbeat_timeout=5.0)
    t = 0.1
    for k in range(100):
        assert core.command_lengths(0, HOME + 1e-6 * k, 0.0, t).ok
        feed_status(core, t + 0.019, steps=[k] * 6, seq=(int(core.sequence[0]) - 1) % 256)
        feed_heartbeat(core, t + 0.019)
        core.tick(t + 0.019)
        t += 0.02
    assert core.mode[0] == DriverState.READY, core.fault_reasons


def test_an_axis_never_heard_from_is_judged_from_the_activation():
    """At a low status rate (2 Hz: a status every 0.5 s) the first look after activation may
    come before the first status: that is not silence yet, only `watchdog_timeout` after it is."""
    core = make_core(watchdog_timeout=5.0, heartbeat_timeout=10.0)
    core.opened(0.0)
    feed_heartbeat(core, 0.0)
    core.activate(1.0)
    assert len(core.tick(1.1)) == 0 and core.mode[0] == DriverState.READY
    assert len(core.tick(5.9)) == 0 and core.mode[0] == DriverState.READY
    feed_heartbeat(core, 6.0)
    core.tick(6.1)
    assert core.mode[0] == DriverState.FAULT and any("watchdog" in r for r in core.fault_reasons[0])


def test_watchdog_trips_latches_and_recover_holds_position():
    core = ready_core(watchdog_timeout=0.3, heartbeat_timeout=10.0)
    core.command_lengths(0, HOME + 1e-4, 0.0, 0.02)
    feed_status(core, 0.05, steps=[50] * 6)
    assert len(core.tick(0.3)) == 0
    frames = core.tick(0.4)
    assert core.mode[0] == DriverState.FAULT and any("watchdog" in r for r in core.fault_reasons[0])
    assert functions(frames) == [Function.EMERGENCY_STOP]
    assert len(core.tick(0.5)) == 0  # latched once, not re-sent every tick
    assert not core.command_lengths(0, HOME, 0.0, 0.5).ok
    assert not core.recover(0, 0.5).ok  # no current status yet
    feed_status(core, 0.55, steps=[50] * 6, seq=0)
    assert core.mode[0] == DriverState.FAULT  # statuses are back, still latched
    outcome = core.recover(0, 0.56)
    assert outcome.ok and core.mode[0] == DriverState.READY
    commands = decoded(outcome.frames).commands
    assert commands["clear_fault"].all() and (commands["target_steps"] == 50).all()  # stay where it stands
    assert core.axis_diagnostics(0, 0, 0.56).level == OK


def test_faults_in_statuses_latch_once_and_old_statuses_do_not_relatch():
    core = ready_core()
    frames, _ = feed_status(core, 0.05, faults=Fault.STALL, state=AxisState.FAULT)
    assert core.mode[0] == DriverState.FAULT and core.fault_reasons[0] == ["v1: stall"]
    assert functions(frames) == [Function.EMERGENCY_STOP]
    entry = core.axis_diagnostics(0, 0, 0.05)
    assert entry.level == ERROR and entry.message == "v1: stall"
    outcome = core.recover(0, 0.06)
    seq = int(decoded(outcome.frames).commands["sequence"][0])
    feed_status(core, 0.07, faults=Fault.STALL | Fault.ESTOP, state=AxisState.FAULT, seq=seq - 1)
    assert core.mode[0] == DriverState.READY  # sent before the controller saw the recovery
    feed_status(core, 0.08, faults=Fault.STALL, state=AxisState.FAULT, seq=seq)
    assert core.mode[0] == DriverState.FAULT  # the controller still reports it after recovery


def test_a_read_that_holds_statuses_from_before_and_after_the_recovery_judges_each_by_its_own_echo():
    """A reader behind a loaded machine reads several status rounds at once: the rounds the
    controllers sent before they saw the ClearFault still carry the e-stop it clears. Each status
    is judged by its own echo, not by what a later status of the same read showed (that made an
    e-stop the driver itself sent and cleared read as 'not requested by this driver')."""
    core = ready_core()
    assert core.stop(0, 0.1).ok
    feed_status(core, 0.12, faults=Fault.ESTOP, state=AxisState.ESTOP)
    outcome = core.recover(0, 0.15)
    assert outcome.ok and core.mode[0] == DriverState.READY
    seq = int(decoded(outcome.frames).commands["sequence"][0])
    echo = np.zeros(6, dtype=np.int64)
    before = codec.encode_axis_statuses(int(core.ids[0]), np.arange(6), [0] * 6, int(AxisState.ESTOP), True, True,
                                        False, False, np.full(6, int(Fault.ESTOP)), seq - 1, 0)
    after = codec.encode_axis_statuses(int(core.ids[0]), np.arange(6), [0] * 6, int(AxisState.IDLE), True, True,
                                       False, False, echo, seq, 0)
    frames, _ = feed(core, FrameArray.concat([before, after]), 0.2)
    assert core.mode[0] == DriverState.READY and core.fault_reasons[0] == [], core.fault_reasons[0]
    assert len(frames) == 0
    # and a status after the recovery that still shows an e-stop is one (not ours any more)
    feed_status(core, 0.25, faults=Fault.ESTOP, state=AxisState.ESTOP, seq=seq)
    assert core.mode[0] == DriverState.FAULT and "not requested by this driver" in core.fault_reasons[0][0]


def test_following_error_at_rest_and_restart_detection():
    core = ready_core(following_error=5 * STEP)
    core.command_lengths(0, HOME + 100 * STEP, 0.0, 0.02)
    seq = int(core.sequence[0])
    feed_status(core, 0.05, steps=[95] * 6, seq=seq)  # 5 steps off: allowed
    assert core.mode[0] == DriverState.READY
    feed_status(core, 0.06, steps=[94] + [100] * 5, seq=seq)
    assert core.mode[0] == DriverState.FAULT and core.fault_reasons[0] == ["v1: following error -6 steps at rest"]
    core2 = ready_core()
    feed(core2, codec.encode_heartbeats(1, 3, 1, 2, 0), 0.1)
    assert core2.mode[0] == DriverState.FAULT and "restarted" in core2.fault_reasons[0][0]


def test_unhomed_axes_read_as_not_homed_and_refuse_commands_until_homing_completes():
    core = make_core()
    core.opened(0.0)
    feed_heartbeat(core, 0.0)
    feed_status(core, 0.0, homed=False)
    core.activate(0.0)
    assert core.state_of(0) == DriverState.NOT_HOMED and not core.hexapod_state(0).homed
    refused = core.command_lengths(0, HOME, 0.0, 0.01)
    assert not refused.ok and "not homed" in refused.message
    homing = core.home(0, 0.02)
    assert homing.ok and decoded(homing.frames).commands["home"].all()
    seq = int(core.sequence[0])
    feed_status(core, 0.03, state=AxisState.HOMING, homed=False, seq=seq)
    assert core.state_of(0) == DriverState.HOMING and not core.command_lengths(0, HOME, 0.0, 0.03).ok
    feed_status(core, 0.05, state=AxisState.IDLE, homed=True, seq=seq)
    assert core.state_of(0) == DriverState.READY and core.command_lengths(0, HOME, 0.0, 0.06).ok


def test_a_controller_reset_then_recover_leaves_the_hexapod_not_homed():
    core = ready_core()
    frames, _ = feed_status(core, 0.05, faults=Fault.RESET, state=AxisState.DISABLED, homed=False,
                            faulted_axes=range(6))
    assert core.mode[0] == DriverState.FAULT
    feed_heartbeat(core, 0.06, boot=1)  # the same restart: no second reason per axis
    assert all("controller reset" in r for r in core.fault_reasons[0]), core.fault_reasons
    assert core.recover(0, 0.07).ok
    feed_status(core, 0.08, homed=False, state=AxisState.DISABLED)
    assert core.state_of(0) == DriverState.NOT_HOMED
    assert "not homed" in core.command_lengths(0, HOME, 0.0, 0.09).message


def test_foreign_unknown_and_malformed_frames_are_counted():
    core = ready_core()
    before = core.mode[0]
    junk = FrameArray.concat([
        FrameArray.classic([0x7F0], np.zeros((1, 0), np.uint8)),  # unknown function
        FrameArray.classic([0x208], np.array([[1, 2]], np.uint8)),  # AxisStatus of 2 bytes: malformed
        codec.encode_axis_statuses(2, 0, 5, int(AxisState.IDLE), True, True),  # a hexapod not served here
        codec.encode_axis_commands(1, 0, 5, 1, 1, True),  # another host's command
    ])
    feed(core, junk, 0.1)
    core.on_bad_lines([b"t2Z8XYZ\r"])
    assert (core.stats.unknown_frames, core.stats.malformed_frames, core.stats.foreign_frames) == (1, 2, 2)
    assert core.mode[0] == before
    entry = core.bus_diagnostics(None)
    assert entry.level == OK and entry.values["malformed_frames"] == "2"


def test_stop_latches_and_diagnostic_levels():
    assert make_core().axis_diagnostics(0, 0, 0.0).level == STALE
    core = ready_core()
    outcome = core.stop(0, 0.1)
    assert outcome.ok and core.mode[0] == DriverState.STOPPED
    feed_status(core, 0.12, faults=Fault.ESTOP, state=AxisState.ESTOP)
    assert core.mode[0] == DriverState.STOPPED  # our own e-stop is not a fault
    assert "~/recover" in core.command_lengths(0, HOME, 0.0, 0.13).message
    assert core.driver_diagnostics(0).level == WARN
    assert not core.enable(0, True, 0.14).ok
    assert core.recover(0, 0.15).ok and core.mode[0] == DriverState.READY


def test_stop_or_fault_while_inactive_still_holds_after_activation():
    core = make_core()
    core.opened(0.0)
    feed_heartbeat(core, 0.0)
    feed_status(core, 0.0)
    assert core.stop(0, 0.01).ok and core.mode[0] == DriverState.INACTIVE
    core.activate(0.02)
    assert core.mode[0] == DriverState.STOPPED
    core2 = make_core()
    core2.opened(0.0)
    feed_heartbeat(core2, 0.0)
    feed_status(core2, 0.0)
    feed(core2, codec.encode_heartbeats(1, 2, 7, 1, 0), 0.01)  # restart while inactive
    core2.activate(0.02)
    assert core2.mode[0] == DriverState.FAULT and "restarted" in core2.fault_reasons[0][0]


BUS = (HexapodEntry(3, "/s/m000"), HexapodEntry(7, "/s/m001"), HexapodEntry(12, "/s/m002"))


def test_one_bus_many_hexapods_a_fault_on_one_stops_that_one_only():
    core = ready_core(BUS)
    assert [core.state_of(i) for i in range(3)] == [DriverState.READY] * 3
    frames, _ = feed_status(core, 0.05, faults=Fault.STALL, state=AxisState.FAULT, index=1)
    assert [core.mode[i] for i in range(3)] == [DriverState.READY, DriverState.FAULT, DriverState.READY]
    assert [parse_id(int(i)).hexapod for i in frames.ids] == [7]  # the e-stop of that hexapod only
    assert core.command_lengths(0, HOME + 1e-4, 0.0, 0.06).ok and core.command_lengths(2, HOME, 0.0, 0.06).ok
    assert not core.command_lengths(1, HOME, 0.0, 0.06).ok
    assert core.fault_reasons[0] == [] and core.fault_reasons[2] == []
    assert core.recover(1, 0.07).ok and core.mode[1] == DriverState.READY


def test_a_full_set_of_statuses_is_announced_per_hexapod():
    core = ready_core(BUS)
    _, ready = feed_status(core, 0.1, index=2)
    assert ready.tolist() == [2]
    both = FrameArray.concat([codec.encode_axis_statuses(h, np.arange(6), 0, int(AxisState.IDLE), True, True,
                                                         sequence_echo=int(core.sequence[core.index_of[h]]))
                              for h in (3, 7)])
    _, ready = feed(core, both, 0.2)
    assert ready.tolist() == [0, 1]


def test_a_lost_bus_faults_every_hexapod_and_each_recovers_alone():
    core = ready_core(BUS)
    core.link_lost("receive failed", 0.1)
    assert all(core.mode[i] == DriverState.FAULT for i in range(3))
    assert not core.recover(0, 0.2).ok  # the link is down
    core.link_restored(0.3)
    for i in range(3):
        feed_heartbeat(core, 0.31, index=i)
        feed_status(core, 0.31, seq=0, index=i)
    assert core.recover(2, 0.32).ok
    assert [core.mode[i] for i in range(3)] == [DriverState.FAULT, DriverState.FAULT, DriverState.READY]


def test_after_the_link_returns_only_the_controllers_own_reports_count():
    """The link may come back to other controllers (a simulator or a controller restarted within
    the watchdog, whose axes stand at home): what was reported before the loss no longer says
    where the axes are. A recovery waits for their own statuses and holds them where they report;
    before, it held them at the old positions, so they moved there (a flaky end-to-end run)."""
    core = ready_core(watchdog_timeout=0.5, heartbeat_timeout=1.0)
    there = [600, 600, 600, -500, 251, 251]
    assert core.command_lengths(0, core.mapping.lengths_of(0, there), 0.0, 0.02).ok
    feed_status(core, 0.05, steps=there)
    feed_heartbeat(core, 0.05)
    assert core.mode[0] == DriverState.READY and core.actual[0].tolist() == there
    core.link_lost("receive failed", 0.1)
    core.link_restored(0.2)  # 0.15 s after the last status: well within the watchdog
    refused = core.recover(0, 0.25)
    assert not refused.ok and "no current status" in refused.message and len(refused.frames) == 0
    assert not core.command_lengths(0, HOME, None, 0.25).ok
    # the new controllers get the heartbeat timeout from the link's return to be heard (no
    # "heartbeat lost" at the first look), then the watchdog judges them as after an activation
    assert len(core.tick(0.3)) == 0 and not [r for r in core.fault_reasons[0] if "heartbeat" in r]
    feed_status(core, 0.35, seq=0)
    refused = core.recover(0, 0.36)
    assert not refused.ok and "no heartbeat" in refused.message
    feed_heartbeat(core, 0.37, boot=0)
    recovered = core.recover(0, 0.38)
    assert recovered.ok, recovered.message
    assert targets(recovered.frames) == [0] * 6  # held where they stand now, not at 600, ..., 251
    assert core.mode[0] == DriverState.READY


def test_an_activation_before_every_axis_reported_holds_them_once_they_have():
    """Heartbeats came, statuses not yet (a slow status rate): the activation has nothing to
    hold. The hold goes out, once, when the last axis reports, where each stands and enabled;
    before, the controllers stayed disabled until the first leg command."""
    core = make_core()
    core.opened(0.0)
    feed_heartbeat(core, 0.0)
    assert len(core.activate(0.01)) == 0 and core.mode[0] == DriverState.READY
    codec_frames = codec.encode_axis_statuses(int(core.ids[0]), np.arange(3), [5, 6, 7], int(AxisState.IDLE),
                                              True, True, False, False, np.zeros(3, dtype=np.int64), 0, 0)
    out, _ = feed(core, codec_frames, 0.1)
    assert len(out) == 0  # three of six: still nothing known to hold
    out, _ = feed_status(core, 0.2, steps=(5, 6, 7, 8, 9, 10), seq=0)
    assert targets(out) == [5, 6, 7, 8, 9, 10] and all(decoded(out).commands["enable"])
    out, _ = feed_status(core, 0.3, steps=(5, 6, 7, 8, 9, 10))
    assert len(out) == 0  # once
    assert core.command_lengths(0, core.mapping.lengths_of(0, [5, 6, 7, 8, 9, 12]), 0.0, 0.31).ok


def test_silence_is_judged_up_to_when_the_bus_was_really_read():
    """A reader thread starved of the CPU reads late; that is not silent controllers. Silence is
    judged up to the moment the bus was read, and a reader stalled far beyond the watchdog is a
    fault of its own."""
    core = ready_core(watchdog_timeout=0.3, heartbeat_timeout=0.6)
    assert len(core.tick(0.9, observed=0.02)) == 0 and core.mode[0] == DriverState.READY
    feed_status(core, 0.95)
    feed_heartbeat(core, 0.95)
    assert len(core.tick(0.96, observed=0.96)) == 0 and core.mode[0] == DriverState.READY
    frames = core.tick(3.0, observed=1.0)
    assert core.mode[0] == DriverState.FAULT and "has not been read for over 1.5 s" in core.fault_reasons[0][0]
    assert functions(frames) == [Function.EMERGENCY_STOP]
    core.tick(3.5, observed=1.0)  # still stalled: the same fault, not one more reason every tick
    assert len([r for r in core.fault_reasons[0] if "has not been read" in r]) == 1, core.fault_reasons[0]
