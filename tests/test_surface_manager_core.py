"""The surface manager's pure core: master states from what they report, lost commands re-sent."""
from __future__ import annotations

import numpy as np
import pytest

from hexapod_ros.surface.config import ManagerConfig
from hexapod_ros.surface.layout import LayoutConfig, generate_layout
from hexapod_ros.surface.manager import FAULTED, LOST, MOVING, REACHED, REJECTED, SurfaceManager
from hexapod_ros.surface.model import SurfaceModel

MODEL = SurfaceModel.from_config(layout=generate_layout(LayoutConfig(diameter=6.0, central_hole_diameter=0.0)))
CFG = ManagerConfig(status_timeout=2.0, resend_period=1.0)


def _manager(heard_at: float | None = 0.0):
    """A manager at 70 deg; every master has reported itself idle at `heard_at` (None: not yet)."""
    m = SurfaceManager(MODEL, CFG)
    m.set_elevation(70.0)
    if heard_at is not None:
        for k in range(MODEL.n_masters):
            m.on_status(k, "idle", "", heard_at)
    return m


def test_a_master_not_heard_from_is_lost_and_not_commanded_until_it_reports():
    """Nothing is assumed of a master before it reports: not reached, not commanded (a command
    to a master whose driver may not even run would be reported as accepted by nobody)."""
    m = _manager(heard_at=None)
    assert m.states(0.0) == [LOST] * MODEL.n_masters
    assert m.state(0.0).reasons == ["not heard from yet"] * MODEL.n_masters
    assert m.update(0.0) == {}
    for k in range(MODEL.n_masters):
        m.on_status(k, "idle", "", 0.1)
    assert m.needs_refit(0.1)
    cmds = m.update(0.1)
    assert sorted(cmds) == list(range(MODEL.n_masters))
    assert m.states(0.2) == [MOVING] * MODEL.n_masters  # commanded, no pose yet


def test_states_from_reports_and_timeouts():
    m = _manager()
    cmds = m.update(0.0)
    assert sorted(cmds) == list(range(7))
    m.on_pose(0, cmds[0] + [2e-6, 0, 0, 0, 0, 0], 0.5)  # within 5 um
    m.on_status(0, "idle", "", 0.5)
    m.on_pose(1, cmds[1] + [1e-5, 0, 0, 0, 0, 0], 0.5)  # 10 um away
    m.on_status(1, "moving", "", 0.5)
    m.on_status(2, "fault", "driver: v1: stall", 0.5)
    m.on_status(3, "rejected", "outside the workspace", 0.5)
    for k in (4, 5):
        m.on_status(k, "idle", "", 0.5)
    states = m.states(1.0)
    assert states[:4] == [REACHED, MOVING, FAULTED, REJECTED]
    assert states[6] == MOVING  # no pose yet, its status within the timeout
    assert m.states(2.6)[6] == LOST and m.states(2.6)[0] == LOST  # 2 s without anything


def test_lost_commands_are_resent_and_accepted_ones_are_not():
    m = _manager()
    cmds = m.update(0.0)
    for k in range(7):
        m.on_status(k, "idle", "", 0.2)  # statuses, but nobody took the command
    m.on_status(3, "moving", "", 0.3)
    m.on_target(3, cmds[3], 0.3)  # 3 accepted it
    assert m.resends(0.5) == {}  # too early
    again = m.resends(1.1)
    assert sorted(again) == [0, 1, 2, 4, 5, 6]
    assert again[0] == pytest.approx(cmds[0])
    assert m.resends(1.5) == {}  # the period restarts
    m.on_pose(0, cmds[0], 1.6)
    assert 0 not in m.resends(2.2)  # reached


def test_a_master_idle_at_an_earlier_target_close_to_the_command_gets_the_command_again():
    """Its reported target is within the reach tolerance of the command but is not the command:
    the command did not arrive (the 30-minute soak: a master idle 5.3 um from its command, past
    the 5 um tolerance, was never sent it again because its earlier target was 4 um away)."""
    m = _manager()
    cmds = m.update(0.0)
    earlier = cmds[0] + [4e-6, 0, 0, 0, 0, 0]
    m.on_target(0, earlier, 0.2)
    m.on_pose(0, earlier + [1.3e-6, 0, 0, 0, 0, 0], 0.3)  # on its target's steps, 5.3 um from the command
    m.on_status(0, "idle", "", 0.3)
    assert m.states(0.4)[0] == MOVING
    again = m.resends(1.1)
    assert 0 in again and again[0] == pytest.approx(cmds[0])
    m.on_target(0, cmds[0].copy(), 1.2)  # now it has it: not sent again
    assert 0 not in m.resends(2.3)


def test_unavailable_masters_are_held_in_the_refit():
    m = _manager()
    m.update(0.0)
    m.on_status(2, "fault", "stall", 0.1)
    for k in (0, 1, 3, 4, 5, 6):
        m.on_status(k, "idle", "", 0.1)
    assert m.needs_refit(0.2)
    cmds = m.update(0.2)
    assert 2 not in cmds
    expected = MODEL.fit(MODEL.deformation(70.0), fixed={2: np.zeros(6)})
    for k, pose in cmds.items():
        assert pose == pytest.approx(expected.master_poses[k])
    state = m.state(0.3)
    assert state.unavailable_masters == [2]
    assert state.affected_slaves == [i for i, s in enumerate(MODEL.layout.slaves) if 2 in s.masters]


def test_a_master_whose_driver_does_not_execute_motion_is_unavailable():
    m = _manager()
    m.on_status(0, "unavailable", "driver disabled: call its ~/enable true", 0.1)
    assert m.master_state(0, 0.2) == FAULTED and 0 in m.unavailable(0.2)


def test_a_master_cut_off_is_lost_within_the_default_bound_and_rejoins_on_its_next_report():
    """The default configuration: a master that reported every 0.5 s (a sector at rest) and then
    nothing is lost once 1.5 s passed (within 2 s of its last report), its panel and slaves are
    flagged, the others re-fitted around it where it was last seen; its first report after the
    cut makes it available again and the next update commands it."""
    cfg = ManagerConfig()
    assert cfg.status_timeout + 0.5 <= 2.0  # lost within 2 s of the cut, with 0.5 s between reports
    m = SurfaceManager(MODEL, cfg)
    m.set_elevation(70.0)
    for k in range(MODEL.n_masters):
        m.on_status(k, "idle", "", 0.0)
    cmds = m.update(0.0)
    for t in np.arange(0.0, 3.01, 0.5):  # every master reports at rest, twice a second
        for k in range(MODEL.n_masters):
            m.on_pose(k, cmds[k], t)
            m.on_status(k, "idle", "", t)
    cut = 3
    for t in np.arange(3.5, 4.51, 0.5):  # master 3's host is cut off after t = 3.0
        for k in set(range(MODEL.n_masters)) - {cut}:
            m.on_pose(k, cmds[k], t)
            m.on_status(k, "idle", "", t)
    assert m.states(4.4)[cut] == REACHED  # 1.4 s of silence: within the bound
    assert m.states(4.51)[cut] == LOST and m.needs_refit(4.51)
    state = m.state(4.51)
    assert state.unavailable_masters == [cut] and "1.5 s" in state.reasons[cut]
    assert state.affected_slaves == [i for i, s in enumerate(MODEL.layout.slaves) if cut in s.masters]
    assert state.flagged[MODEL.layout.masters[cut].panel]
    m.set_elevation(40.0)
    refit = m.update(4.6)
    assert cut not in refit and sorted(refit) == [k for k in range(MODEL.n_masters) if k != cut]
    expected = MODEL.fit(m.deformation(), fixed={cut: cmds[cut] - m.home})
    assert refit[0] == pytest.approx(expected.master_poses[0], abs=1e-12)
    assert m.resends(10.0).keys() <= set(refit)  # nothing is ever re-sent to a lost master
    for k in range(MODEL.n_masters):  # the others go on reporting; the cut one is back
        m.on_pose(k, cmds[k], 12.0)
        m.on_status(k, "idle", "", 12.0)
    assert m.states(12.0)[cut] != LOST and m.needs_refit(12.0)
    back = m.update(12.0)
    assert back[cut] == pytest.approx(MODEL.fit(m.deformation()).master_poses[cut], abs=1e-12)
