"""The surface manager's pure core: master states from what they report, lost commands re-sent."""
from __future__ import annotations

import numpy as np
import pytest

from hexapod_ros.surface.config import ManagerConfig
from hexapod_ros.surface.layout import LayoutConfig, generate_layout
from hexapod_ros.surface.manager import FAULTED, LOST, MOVING, REACHED, REJECTED, SurfaceManager
from hexapod_ros.surface.model import SurfaceModel

MODEL = SurfaceModel.from_config(layout=generate_layout(LayoutConfig(diameter=6.0, central_hole_diameter=0.0)))
CFG = ManagerConfig(status_timeout=2.0, resend_period=1.0, rejoin_period=0.0)  # rejoin: its own tests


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
    cut brings it back once no other master has come back for rejoin_period (1 s), and the next
    update commands it."""
    cfg = ManagerConfig()
    assert cfg.status_timeout + 0.5 <= 2.0  # lost within 2 s of the cut, with 0.5 s between reports
    m = SurfaceManager(MODEL, cfg)
    m.set_elevation(70.0)
    for k in range(MODEL.n_masters):
        m.on_status(k, "idle", "", -1.0)
    assert m.update(-0.1) == {}  # heard for the first time: waiting for the others
    cmds = m.update(0.0)
    assert sorted(cmds) == list(range(MODEL.n_masters))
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
    for t in np.arange(5.0, 12.01, 0.5):  # the others go on reporting; at 12 s the cut one is back
        for k in range(MODEL.n_masters):
            if k != cut or t == 12.0:
                m.on_pose(k, cmds[k], t)
                m.on_status(k, "idle", "", t)
    assert m.states(12.9)[cut] == LOST and not m.needs_refit(12.9)
    assert m.state(12.9).reasons[cut] == "back; joins once no other master has come back for 1 s"
    for k in range(MODEL.n_masters):
        m.on_pose(k, cmds[k], 12.5)
        m.on_status(k, "idle", "", 12.5)
    assert m.states(13.0)[cut] != LOST and m.needs_refit(13.0)
    back = m.update(13.0)
    assert back[cut] == pytest.approx(MODEL.fit(m.deformation()).master_poses[cut], abs=1e-12)


def _cut_and_staggered_return(rejoin_period: float, returns: dict[int, float]):
    """The 6 m surface at 70 deg, masters reporting their commands every 0.5 s; after 3 s the
    masters in `returns` go silent (their host is cut off), the piston is raised while they are
    lost, and each comes back at its time in `returns`. The node's timer is emulated every 0.1 s
    (re-fit when needed, then resends). Returns the manager and every command sent to a cut
    master after the cut, as (time, master, pose)."""
    m = SurfaceManager(MODEL, ManagerConfig(rejoin_period=rejoin_period))
    m.set_elevation(70.0)
    commands = {}
    sent = []

    def send(t, out):
        commands.update(out)
        sent.extend((t, k, pose) for k, pose in out.items() if k in returns and t > 3.0)

    for k in range(MODEL.n_masters):
        m.on_status(k, "idle", "", -1.0)
    send(0.0, m.update(0.0))
    for t in np.round(np.arange(0.0, 12.01, 0.1), 3):
        if t % 0.5 < 1e-9:
            for k in range(MODEL.n_masters):
                if k not in returns or t <= 3.0 or t >= returns[k]:
                    m.on_pose(k, commands[k], t)
                    m.on_status(k, "idle", "", t)
        if t == 5.0:
            m.set_zernike([1.2e-3])
            send(t, m.update(t))
        if m.needs_refit(t):
            send(t, m.update(t))
        send(t, m.resends(t))
    return m, sent


def test_masters_coming_back_one_by_one_join_together_in_one_refit():
    """A cut host's masters come back one by one (each at its first refresh after the link
    returns). Re-fitting at each return would command the first ones back with the others held
    at their stale poses, which the coupled fit can put far off (the multi-host test: 2,600
    steps beyond both the held and the final pose); grouped, each is commanded once, to where
    the fit with all of them free puts it."""
    returns = {0: 8.0, 1: 8.5, 2: 9.0}
    m, sent = _cut_and_staggered_return(1.0, returns)
    assert [(t, k) for t, k, _ in sent] == [(10.0, 0), (10.0, 1), (10.0, 2)]  # 1 s after the last
    final = MODEL.fit(m.deformation()).master_poses
    for _, k, pose in sent:
        assert pose == pytest.approx(final[k], abs=1e-12)
    assert m.states(12.0)[:3] == [REACHED] * 3
    # each on its own (rejoin_period 0): a command with the others still held, then another
    _, alone = _cut_and_staggered_return(0.0, returns)
    first = {k: pose for t, k, pose in reversed(alone)}
    assert len(alone) > len(returns)
    assert max(np.abs(first[k] - final[k])[:3].max() for k in returns) > 1e-5


def test_a_group_that_keeps_growing_is_admitted_five_rejoin_periods_after_its_first():
    """Masters that come back 0.9 s apart (each within the 1 s period of the one before) do not
    keep the first ones out for ever: the group is admitted 5 s after its first came back, and
    one back after that starts a group of its own."""
    returns = {k: round(8.0 + 0.9 * k, 1) for k in range(MODEL.n_masters)}  # 8.0 ... 13.4
    m = SurfaceManager(MODEL, ManagerConfig())
    states = {}
    for t in np.round(np.arange(8.0, 14.51, 0.1), 3):
        for k, back in returns.items():
            if t >= back:
                m.on_status(k, "idle", "", t)
        states[t] = m.states(t)
    assert states[12.9] == [LOST] * MODEL.n_masters
    assert states[13.0] == [REACHED] * 6 + [LOST]  # the 7th not heard from yet
    assert states[13.4][6] == LOST and "joins once" in m.state(13.4).reasons[6]
    assert states[14.3][6] == LOST and states[14.4] == [REACHED] * MODEL.n_masters


def test_a_command_from_before_a_master_was_lost_is_never_resent_to_it():
    """A command published while a master's host was cut off (the manager not knowing yet) is
    in its entry of the table; once the master is back, only a re-fit may command it, whatever
    order the node's timers run in."""
    m = SurfaceManager(MODEL, ManagerConfig())
    m.set_elevation(70.0)
    for k in range(MODEL.n_masters):
        m.on_status(k, "idle", "", -1.0)
    m.update(0.0)
    m.set_zernike([3.0e-3])
    queued = m.update(0.1)[0]  # to master 0, whose host was cut off at 0.0
    for t in np.arange(0.5, 7.01, 0.5):
        for k in range(MODEL.n_masters):
            if k != 0 or t >= 4.0:  # master 0 back at 4 s
                m.on_status(k, "idle", "", t)
        if t == 2.0:
            assert m.needs_refit(t)
            m.update(t)  # master 0 held where it was
        if t == 3.0:
            m.set_zernike([1.0e-3])  # while it is lost, the shape changes again
            assert 0 not in m.update(t)
        if t == 5.5:
            assert m.states(t)[0] == MOVING  # back and admitted (at 5 s), not re-fitted yet
            assert 0 not in m.resends(t)  # the queued command is not sent
            assert m.needs_refit(t)
            refit = m.update(t)[0]
            assert np.abs(refit - queued).max() > 1e-6
    assert m.resends(7.0)[0] == pytest.approx(refit)  # its own command, neither reached nor taken
