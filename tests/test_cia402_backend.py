"""Cia402Backend against the simulated CiA 402 drives in their own process, over SLCAN on TCP,
without ROS. A second host on the same simulated bus (python-can's slcan) records every frame,
and the tests check them against the CiA 301/402 layouts by hand (struct), not with the code
under test."""
from __future__ import annotations

import json
import math
import socket
import struct
import threading
import time
from dataclasses import replace

import can
import numpy as np
import pytest
from helpers import wait_for

from hexapod_msgs_py.names import DriverState
from hexapod_ros.driver.backend import ERROR, WARN, DriverError
from hexapod_ros.driver.cia402_backend import Cia402Backend, planned_load
from hexapod_ros.driver.cia402_config import Cia402Config
from hexapod_ros.driver.config import DriverConfig, HexapodEntry
from hexapod_ros.driver.transport import TransportConfig, open_bus
from hexapod_ros.kinematics.geometry import HexapodConfig
from hexapod_ros.kinematics.steps import StepConverter
from hexapod_ros.protocol.busload import frame_bits
from hexapod_ros.sim.process import SimDriverProcess

HEXAPOD = HexapodConfig.from_yaml(None)
HOME = np.array([HEXAPOD.geometry.home_height] * 3 + [HEXAPOD.geometry.home_arm_length] * 3)
CONVERTER = StepConverter(HOME, HEXAPOD.step)
STROKES = [HEXAPOD.limits.vertical_stroke] * 3 + [HEXAPOD.limits.horizontal_stroke] * 3
INC = 2e-6  # [m] the default position unit (500 increments/mm)


class Sniffer:
    """Another host on the simulated bus: every frame the backend and the drives send."""

    def __init__(self, channel: str) -> None:
        self.bus = open_bus(TransportConfig(interface="slcan", channel=channel))
        self.frames: list[tuple[float, can.Message]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                batch = self.bus.recv_batch(0.05)
            except Exception:
                return
            now = time.monotonic()
            self.frames += [(now, m) for m in batch.to_messages()]

    def data(self, ident: int, since: float = 0.0) -> list[bytes]:
        return [bytes(m.data) for t, m in list(self.frames) if m.arbitration_id == ident and t >= since]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.bus.shutdown()


class Recorder:
    """The BackendListener: what the backend reported."""

    def __init__(self) -> None:
        self.logs: list[tuple[int, str]] = []
        self.states: list[int] = []
        self.measured: list[tuple[int, list[int]]] = []

    def on_measured(self, index, lengths, raw, stamp) -> None:
        self.measured.append((index, list(raw)))

    def on_state(self, index) -> None:
        self.states.append(index)

    def on_log(self, level, text) -> None:
        self.logs.append((level, text))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Rig:
    def __init__(self, tmp_path, ids=(1,), sim_args=(), port=None) -> None:
        self.tmp = tmp_path
        self.ids = ids
        self.port = port or free_port()
        self.backends: list[Cia402Backend] = []
        self.sim = self._start_sim(sim_args)
        self.sniffer = Sniffer(self.channel)

    def _start_sim(self, sim_args=()) -> SimDriverProcess:
        sim = SimDriverProcess(hexapod_ids=",".join(map(str, self.ids)), control=self.tmp / "ctl", tcp_port=self.port,
                               pty=False, extra=("--protocol", "cia402", *sim_args))
        return sim.start()

    @property
    def channel(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    def backend(self, mode="csp", ids=None, open_timeout=10.0, driver: dict | None = None,
                **cia402) -> tuple[Cia402Backend, Recorder]:
        ids = ids or self.ids
        config = DriverConfig(transport=TransportConfig(interface="slcan", channel=self.channel),
                              accept_unstamped=True, reconnect_period=0.2,
                              hexapods=tuple(HexapodEntry(i, f"/h{i}") for i in ids) if len(ids) > 1 else (),
                              hexapod_id=ids[0], **(driver or {}))
        listener = Recorder()
        backend = Cia402Backend(config, CONVERTER, STROKES, listener, cia402=Cia402Config(mode=mode, **cia402))
        self.backends.append(backend)
        backend.open(open_timeout)
        return backend, listener

    def control(self, line: str) -> str:
        reply = self.sim.control(line)
        assert reply.startswith("ok"), reply
        return reply

    def node(self, node_id: int) -> dict:
        return json.loads(self.control(f"state node={node_id}")[3:])["nodes"][str(node_id)]

    def close(self) -> None:
        for backend in self.backends:
            backend.close()
        self.sniffer.close()
        self.sim.stop()


@pytest.fixture
def rig(tmp_path):
    rigs = []

    def make(**kwargs) -> Rig:
        r = Rig(tmp_path, **kwargs)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


def ready(backend, index=0, timeout=10.0) -> None:
    assert wait_for(lambda: backend.state(index).state == DriverState.READY, timeout), backend.state(index)


def settled(backend, index, expected, timeout=15.0) -> None:
    assert wait_for(lambda: (m := backend.measured(index)) is not None and m[1] == list(expected), timeout), \
        (backend.measured(index), list(expected))


def move(backend, index, delta_m) -> list[int]:
    """Command home + delta [m]; returns the expected increments."""
    outcome = backend.command(index, HOME + np.asarray(delta_m), None, time.monotonic())
    assert outcome.ok, outcome.message
    return [int(round(d / INC)) for d in delta_m]


def sdo_download(node: int, index: int, sub: int, value: int, size: int) -> bytes:
    """The expedited SDO download request a client sends (CiA 301): ccs 1, e=1, s=1, n = 4 - size."""
    command = {1: 0x2F, 2: 0x2B, 4: 0x23}[size]
    return struct.pack("<BHB", command, index, sub) + value.to_bytes(4, "little")


def test_open_configures_pdo_mapping_over_sdo_and_runs_sync(rig):
    r = rig()
    backend, listener = r.backend()
    assert wait_for(lambda: b"\x01\x03" in r.sniffer.data(0x000), 5)  # NMT start node 3: configured
    requests = r.sniffer.data(0x603)
    # RPDO1 of node 3: invalidate, synchronous (type 1), count 0, the three entries, count 3, valid
    expected = [sdo_download(3, 0x1400, 1, 0x80000203, 4), sdo_download(3, 0x1400, 2, 1, 1),
                sdo_download(3, 0x1600, 0, 0, 1), sdo_download(3, 0x1600, 1, 0x60400010, 4),
                sdo_download(3, 0x1600, 2, 0x607A0020, 4), sdo_download(3, 0x1600, 3, 0x60600008, 4),
                sdo_download(3, 0x1600, 0, 3, 1), sdo_download(3, 0x1400, 1, 0x00000203, 4)]
    at = [requests.index(frame) for frame in expected]
    assert at == sorted(at), "RPDO1 configured in CiA 301 order"
    for frame in (sdo_download(3, 0x1A00, 1, 0x60410010, 4), sdo_download(3, 0x1A00, 2, 0x60640020, 4),
                  sdo_download(3, 0x1A00, 3, 0x603F0010, 4), sdo_download(3, 0x1A01, 1, 0x60610008, 4),
                  sdo_download(3, 0x1801, 2, 255, 1), sdo_download(3, 0x1401, 1, 0x80000303, 4),
                  sdo_download(3, 0x1017, 0, 100, 2), sdo_download(3, 0x1016, 1, (127 << 16) | 1000, 4),
                  sdo_download(3, 0x6060, 0, 8, 1), sdo_download(3, 0x60C2, 1, 20, 1),
                  sdo_download(3, 0x6081, 0, 10_000, 4)):  # speed_limit 0.02 m/s at 500 increments/mm
        assert frame in requests, frame.hex()
    # then SYNC (no data) at the control rate, RPDO1 (7 bytes) and TPDO1 (8 bytes) per drive
    since = time.monotonic()
    assert wait_for(lambda: len(r.sniffer.data(0x080, since)) > 10, 10)  # a window of SYNCs
    until = time.monotonic()
    assert wait_for(lambda: any(t > until for t, _ in list(r.sniffer.frames)), 5)
    syncs = r.sniffer.data(0x080, since)
    assert len(syncs) > 5 and set(syncs) == {b""}  # SYNC without a counter
    # every SYNC is answered by one TPDO1 of each drive (the rate itself is measured in docs/cia402.md)
    assert abs(len(r.sniffer.data(0x183, since)) - len(syncs)) <= 3
    assert {len(d) for d in r.sniffer.data(0x203, since)} == {7}
    assert {len(d) for d in r.sniffer.data(0x183, since)} == {8}
    assert set(r.sniffer.data(0x77F, since)) == {b"\x05"}  # the driver's own heartbeat
    assert any("2 um step is kept" in text for _, text in listener.logs)
    assert backend.state(0).state == DriverState.INACTIVE


def test_enable_through_the_state_machine_and_csp_moves_to_the_increment(rig):
    r = rig()
    backend, listener = r.backend()
    assert wait_for(lambda: r.sniffer.data(0x201), 5)  # the recorder has caught up with the cycle
    since = time.monotonic()
    backend.activate(time.monotonic())
    ready(backend)  # READY at once: commands are taken while the drives are being enabled

    def statuses():
        return [struct.unpack_from("<H", d)[0] & 0x6F for d in r.sniffer.data(0x181, since)]
    assert wait_for(lambda: statuses() and statuses()[-1] == 0x27, 10)  # operation enabled (CiA 402 masks)
    assert 0x21 in statuses() and 0x23 in statuses()  # through ready to switch on and switched on
    before = [struct.unpack_from("<H", d)[0] for t, d in
              [(t, bytes(m.data)) for t, m in list(r.sniffer.frames) if m.arbitration_id == 0x201] if t < since]
    assert before and before[-1] == 0x0006  # inactive: shutdown (ready to switch on)
    words = [struct.unpack_from("<H", d)[0] for d in r.sniffer.data(0x201, since)]
    first = [w for k, w in enumerate(words) if (k == 0 or w != words[k - 1]) and w != 0x0006]
    assert first[:2] == [0x0007, 0x000F]  # then switch on, enable operation
    since = time.monotonic()
    expected = move(backend, 0, [0.001, 0.000002, 0.0, 0.0, -0.0005, 0.0])
    settled(backend, 0, expected)
    assert r.node(1)["actual"] == 500 and r.node(2)["actual"] == 1 and r.node(5)["actual"] == -250
    # the set-points of node 1 climb at most speed_limit * period per SYNC: 0.02 m/s * 20 ms = 200 increments
    assert wait_for(lambda: any(struct.unpack_from("<i", d, 2)[0] == 500 for d in r.sniffer.data(0x201, since)), 5)
    targets = [struct.unpack_from("<i", d, 2)[0] for d in r.sniffer.data(0x201, since)]
    steps = np.abs(np.diff(targets))
    assert targets[-1] == 500 and steps.max() <= 201 and len(set(targets)) > 5
    lengths, raw = backend.measured(0)
    assert raw == expected and np.allclose(lengths - HOME, np.array(expected) * INC, atol=1e-12)
    assert any(index == 0 and raw == expected for index, raw in listener.measured)


def test_profile_position_moves_to_the_increment_with_the_set_point_handshake(rig):
    r = rig()
    backend, _ = r.backend(mode="pp")
    backend.activate(time.monotonic())
    ready(backend)
    since = time.monotonic()
    expected = move(backend, 0, [0.0, -0.0012, 0.0, 0.000004, 0.0, 0.0])
    settled(backend, 0, expected)

    def rpdos():
        return [struct.unpack("<HiB", d) for d in r.sniffer.data(0x202, since)]
    # enable + new set-point + change set immediately, absolute target, PP; then bit 4 down after the acknowledge
    assert wait_for(lambda: (0x003F, -600, 1) in rpdos() and (0x002F, -600, 1) in rpdos(), 5), rpdos()
    assert rpdos().index((0x003F, -600, 1)) < rpdos().index((0x002F, -600, 1))
    acks = [struct.unpack_from("<H", d)[0] & 0x1000 for d in r.sniffer.data(0x182, since)]
    assert any(acks)
    assert r.node(2)["actual"] == -600 and r.node(4)["actual"] == 2


def test_homing_on_unhomed_drives(rig):
    r = rig(sim_args=("--unhomed",))
    backend, listener = r.backend(homed_at_boot=False, homing_method=37, home_offset=1e-4)
    backend.activate(time.monotonic())
    assert wait_for(lambda: backend.state(0).state == DriverState.NOT_HOMED, 10), backend.state(0)
    refused = backend.command(0, HOME, None, time.monotonic())
    assert not refused.ok and "not homed" in refused.message
    since = time.monotonic()
    assert backend.home(0, time.monotonic()).ok
    assert wait_for(lambda: backend.state(0).state == DriverState.HOMING, 5)
    ready(backend, timeout=15)
    assert backend.state(0).homed and backend.measured(0)[1] == [-50] * 6  # position = -home offset

    def rpdos():
        return [struct.unpack("<HiB", d) for d in r.sniffer.data(0x201, since)]
    assert wait_for(lambda: rpdos() and rpdos()[-1][2] == 8, 5)  # back to cyclic synchronous position
    assert any(cw == 0x001F and mode == 6 for cw, _, mode in rpdos())  # homing mode, start bit
    assert backend.command(0, HOME - 50 * INC, None, time.monotonic()).ok  # where it stands: accepted


def test_following_error_faults_the_hexapod_and_recover_holds(rig):
    r = rig()
    backend, listener = r.backend()
    backend.activate(time.monotonic())
    ready(backend)
    expected = move(backend, 0, [0.0004, 0.0, 0.0, 0.0, 0.0, 0.0])
    settled(backend, 0, expected)
    r.control("fault following-error node=3")
    assert wait_for(lambda: backend.state(0).state == DriverState.FAULT, 5)
    faults = "; ".join(backend.state(0).faults)
    assert "v3 (node 3): drive fault 0x8611 following error" in faults
    assert wait_for(lambda: r.node(1)["state"] in ("QUICK STOP ACTIVE", "SWITCH ON DISABLED"), 5)
    assert any("EMCY 0x8611 following error" in text for _, text in listener.logs)
    diag = {e.name: e for e in backend.diagnostics(0, time.monotonic())}
    assert diag["axis v3"].level == ERROR and "0x8611" in diag["axis v3"].values["last_emcy"]
    refused = backend.command(0, HOME, None, time.monotonic())
    assert not refused.ok and "fault latched" in refused.message
    assert backend.recover(0, time.monotonic()).ok
    ready(backend)
    held = time.monotonic()  # three more position reports of every drive after the recovery
    assert wait_for(lambda: all(len(r.sniffer.data(0x180 + node, held)) >= 3 for node in range(1, 7)), 10)
    assert backend.measured(0)[1] == expected  # recovery holds where the axes stand
    settled(backend, 0, move(backend, 0, [0.0, 0.0, 0.0002, 0.0, 0.0, 0.0]))


def test_emcy_fault_and_emcy_warning_in_the_diagnostics(rig):
    r = rig()
    backend, _ = r.backend()
    backend.activate(time.monotonic())
    ready(backend)
    r.control("fault emcy node=2 code=0x4310")
    assert wait_for(lambda: backend.state(0).state == DriverState.FAULT, 5)
    assert "v2 (node 2): drive fault 0x4310 excess temperature, drive" in "; ".join(backend.state(0).faults)
    assert backend.recover(0, time.monotonic()).ok
    ready(backend)
    r.control("fault emcy node=5 code=0x4210 fault=0")
    assert wait_for(lambda: {e.name: e for e in backend.diagnostics(0, time.monotonic())}["axis h2"].level == WARN, 5)
    entry = {e.name: e for e in backend.diagnostics(0, time.monotonic())}["axis h2"]
    assert entry.message == "EMCY 0x4210 excess temperature, device (error register: generic, temperature)"
    assert backend.state(0).state == DriverState.READY  # a warning does not stop the hexapod
    r.control("clear emcy node=5")
    assert wait_for(lambda: {e.name: e for e in backend.diagnostics(0, time.monotonic())}["axis h2"].level == 0, 5)


def test_reboot_is_detected_the_drive_configured_again_and_recovered(rig):
    r = rig()
    backend, listener = r.backend()
    backend.activate(time.monotonic())
    ready(backend)
    r.control("fault reboot node=4")
    assert wait_for(lambda: backend.state(0).state == DriverState.FAULT, 5)
    assert "h1 (node 4): drive rebooted (boot-up message)" in "; ".join(backend.state(0).faults)
    assert wait_for(lambda: backend.recover(0, time.monotonic()).ok, 10)  # once configured again
    ready(backend)
    assert r.node(4)["boots"] == 2 and r.node(4)["nmt"] == "operational" and r.node(4)["heartbeat_ms"] == 100
    assert any("configured again" in text for _, text in listener.logs)
    settled(backend, 0, move(backend, 0, [0.0, 0.0, 0.0, 0.0006, 0.0, 0.0]))


def test_lost_heartbeat_and_a_silent_drive_are_detected(rig):
    r = rig()
    backend, _ = r.backend()
    backend.activate(time.monotonic())
    ready(backend)
    r.control("fault heartbeat-loss node=6")
    assert wait_for(lambda: backend.state(0).state == DriverState.FAULT, 5)
    assert "h3 (node 6): heartbeat lost" in backend.state(0).faults
    refused = backend.recover(0, time.monotonic())
    assert not refused.ok and "no heartbeat" in refused.message
    r.control("clear heartbeat-loss node=6")
    assert wait_for(lambda: backend.recover(0, time.monotonic()).ok, 5)
    ready(backend)
    r.control("fault silence node=2")  # a pulled cable: no TPDO, no heartbeat, no SDO answer
    assert wait_for(lambda: backend.state(0).state == DriverState.FAULT, 5)
    assert wait_for(lambda: any("v2 (node 2): no status (TPDO1) to" in f for f in backend.state(0).faults), 5)
    assert not backend.recover(0, time.monotonic()).ok
    r.control("clear silence node=2")
    assert wait_for(lambda: backend.recover(0, time.monotonic()).ok, 5)
    ready(backend)


def test_a_reader_held_up_is_not_taken_for_silent_drives(rig):
    """The reader's wait ends empty and its thread runs again only after more than the heartbeat
    timeout (a busy machine); meanwhile the SYNC cycle goes on and the TPDOs and heartbeats pile up
    unread. Silence is judged up to when the reader last had the bus in hand: no fault. A reader
    that stays away beyond 5 x the watchdog is a fault of its own, named, latched once."""
    from hexapod_ros.protocol.frames import FrameArray

    r = rig()
    backend, _ = r.backend()
    backend.activate(time.monotonic())
    ready(backend)
    bus = backend._bus
    real_recv = bus.recv_batch
    hold = {"seconds": 1.6 * backend.config.heartbeat_timeout, "calls": 0}

    def recv_batch(timeout):
        hold["calls"] += 1
        if hold["seconds"]:
            seconds, hold["seconds"] = hold["seconds"], 0.0
            time.sleep(seconds)
            bus.drained = True
            return FrameArray.empty()
        return real_recv(timeout)

    bus.recv_batch = recv_batch
    assert wait_for(lambda: hold["calls"] > 20, 10)  # held up once, then reading again
    assert backend.state(0).state == DriverState.READY, backend.state(0).faults
    hold["seconds"] = 6 * backend.config.watchdog_timeout  # stalled beyond 5 x the watchdog
    assert wait_for(lambda: backend.state(0).state == DriverState.FAULT, 10)
    assert wait_for(lambda: hold["seconds"] == 0.0 and hold["calls"] > 40, 10)
    stalled = [f for f in backend.state(0).faults if "reader is stalled" in f]
    assert len(stalled) == 1, backend.state(0).faults


def test_a_fault_stops_its_own_hexapod_only(rig):
    r = rig(ids=(1, 2))
    backend, _ = r.backend()
    backend.activate(time.monotonic())
    ready(backend, 0)
    ready(backend, 1)
    r.control("fault following-error hexapod=2 axis=v1")  # node 7
    assert wait_for(lambda: backend.state(1).state == DriverState.FAULT, 5)
    assert "v1 (node 7)" in backend.state(1).faults[0]
    assert backend.state(0).state == DriverState.READY
    settled(backend, 0, move(backend, 0, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0003]))
    assert backend.state(1).state == DriverState.FAULT


def test_lost_bus_faults_every_hexapod_and_each_recovers_alone(rig):
    r = rig(ids=(1, 2))
    backend, _ = r.backend()
    backend.activate(time.monotonic())
    ready(backend, 0)
    ready(backend, 1)
    r.sniffer.close()
    r.sim.stop()
    assert wait_for(lambda: all(backend.state(i).state == DriverState.FAULT for i in (0, 1)), 10)
    assert not backend.state(0).link_up and "bus link lost" in backend.state(0).faults[0]
    refused = backend.recover(0, time.monotonic())
    assert not refused.ok and "link" in refused.message
    r.sim = r._start_sim()
    r.sniffer = Sniffer(r.channel)
    assert wait_for(lambda: backend.state(0).link_up, 10)
    assert wait_for(lambda: backend.recover(0, time.monotonic()).ok, 15)  # after every drive is configured again
    ready(backend, 0)
    assert backend.state(1).state == DriverState.FAULT  # the other hexapod waits for its own recover
    assert wait_for(lambda: backend.recover(1, time.monotonic()).ok, 15)
    ready(backend, 1)


def test_after_the_link_returns_a_recovery_holds_the_new_drives_where_they_stand(rig):
    """The bus comes back to other drives (restarted: at their zero): what the old ones reported
    no longer counts. The watchdog is long enough that the old drives' last TPDO would still look
    current; the backend forgets it at the loss, so a recovery waits for the new drives' own
    position. (The stepper driver held at the old positions in this case, and its drives moved
    there; here the configuration after the return usually outlasts the first TPDO, so this test
    guards the rule rather than reproducing a failure.)"""
    r = rig()
    backend, _ = r.backend(driver={"watchdog_timeout": 30.0, "heartbeat_timeout": 30.0})
    backend.activate(time.monotonic())
    ready(backend)
    expected = move(backend, 0, [0.0004, 0.0, 0.0, 0.0, 0.0002, 0.0])
    settled(backend, 0, expected)
    r.sniffer.close()
    r.sim.stop()
    assert wait_for(lambda: backend.state(0).state == DriverState.FAULT, 10)
    r.sim = r._start_sim()
    r.sniffer = Sniffer(r.channel)
    assert wait_for(lambda: backend.state(0).link_up, 10)
    assert wait_for(lambda: backend.recover(0, time.monotonic()).ok, 15)
    ready(backend)
    held = time.monotonic()  # three more position reports of every drive after the recovery
    assert wait_for(lambda: all(len(r.sniffer.data(0x180 + node, held)) >= 3 for node in range(1, 7)), 10)
    assert backend.measured(0)[1] == [0] * 6
    assert [r.node(node)["actual"] for node in range(1, 7)] == [0] * 6  # nothing moved on recovery


def test_requests_return_outcomes_and_never_raise(rig):
    r = rig()
    backend, _ = r.backend()
    now = time.monotonic()
    assert "not active" in backend.command(0, HOME, None, now).message
    assert not backend.recover(0, now).ok and not backend.enable(0, True, now).ok
    backend.activate(now)
    ready(backend)
    now = time.monotonic()
    nan = HOME.copy()
    nan[2] = math.nan
    for lengths, text in ((nan, "non-finite"), (HOME + 0.003, "max_target_jump"), (HOME[:5], "expected 6"),
                          (HOME + np.array([0.03, 0, 0, 0, 0, 0]), "outside its stroke")):
        outcome = backend.command(0, lengths, None, now)
        assert not outcome.ok and text in outcome.message, outcome
    assert not backend.command(0, HOME, 5.0, now).ok  # stale stamp
    assert backend.state(0).last_rejection
    assert backend.stop(0, now).ok
    assert backend.state(0).state == DriverState.STOPPED
    assert not backend.command(0, HOME, None, now).ok and not backend.enable(0, True, now).ok
    assert wait_for(lambda: r.node(1)["state"] in ("QUICK STOP ACTIVE", "SWITCH ON DISABLED"), 5)
    assert backend.recover(0, time.monotonic()).ok
    ready(backend)
    assert backend.enable(0, False, time.monotonic()).ok
    assert wait_for(lambda: r.node(1)["state"] == "READY TO SWITCH ON", 5)
    assert backend.state(0).state == DriverState.DISABLED
    assert backend.enable(0, True, time.monotonic()).ok
    ready(backend)


def test_open_names_the_missing_drives(rig):
    r = rig()
    with pytest.raises(DriverError, match=r"no SDO answer from node 7 \(v1 of hexapod 2\)"):
        r.backend(ids=(2,), open_timeout=1.0)


def test_resolution_reported_and_planned_bus_load():
    base = DriverConfig(transport=TransportConfig(interface="virtual", channel="unused"))
    fine = Cia402Backend(base, CONVERTER, STROKES, cia402=Cia402Config(increments_per_mm=1000.0))
    assert "the 2 um step is kept" in fine.resolution_note
    coarse = Cia402Backend(base, CONVERTER, STROKES, cia402=Cia402Config(increments_per_mm=250.0))
    assert "coarser than the 2 um step: achievable resolution 4 um" in coarse.resolution_note
    with pytest.raises(DriverError, match=r"node ids 127..132 outside 1..127"):
        Cia402Backend(replace(base, hexapod_id=22), CONVERTER, STROKES, cia402=Cia402Config(node_id_base=1))
    # hand-computed worst-case stuffing: SYNC 0 bytes 55 bits, RPDO1 7 bytes 125, TPDO1 8 bytes 135,
    # heartbeat 1 byte 65; one hexapod at 50 Hz: (55 + 6 * 260) * 50 + 6 * 65 * 10 + 65 * 10 bit/s
    assert (frame_bits(0), frame_bits(7), frame_bits(8), frame_bits(1)) == (55, 125, 135, 65)
    assert planned_load(1, 50.0, 0.1, 0.1) == pytest.approx((1615 * 50 + 3900 + 650) / 1e6)
