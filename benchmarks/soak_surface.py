"""Soak: the default surface on its real stack for --minutes N, printed as JSON.

    .venv/bin/python benchmarks/soak_surface.py [--minutes 30] [--control-rate 10] [--fault-every 180]

What `hexapod-ros surface run` starts (simulators, sector processes, recorder, the manager in this
process), then: the elevation tracks slowly between 15 and 90 degrees (`--step` degrees every
new command, each waited until every master reached), and every `--fault-every` seconds a
stall is injected into one master's axis v1 (a different master each time) through its
simulator's control socket; once the manager reports it faulted the fault is cleared in the
simulator and the master recovered through its `pose_command/recover` service, and it must be
reached again at the next elevation.

Reported: the resident memory of every process (after the first minute and at the end, and
the growth), control steps and late ones (and when the late ones came: seconds into the run,
how many), the elevation cycles, every fault and its recovery,
and the bag: readable by the `mcap` library, messages per topic kind, and whether the
recorder's own count equals what the files hold.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

from hexapod_ros.child_process import descendants, stop_process
from hexapod_ros.deploy.host import HostProcesses, start_recorder
from hexapod_ros.deploy.run import write_simulated, write_surface_yaml
from hexapod_ros.memory import allocator_usage, freeze_startup_objects, keep_large_blocks_mapped, release_free_memory_every
from hexapod_ros.surface.deployment import SIM_TRANSPORTS


class MemoryMeter:
    """VmRSS of this process and of every descendant, sampled every `period` [s]."""

    def __init__(self, period: float = 10.0) -> None:
        self.period = period
        self.samples: list[tuple[float, dict[int, tuple[str, int]]]] = []
        self.own: list[tuple[float, dict | None]] = []  # this (the manager's) process: memory.allocator_usage
        self._commands: dict[tuple[int, str], str] = {}  # (pid, command line) -> the one string kept
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    @staticmethod
    def _descendants() -> dict[int, tuple[str, int]]:
        """{pid: (command line, VmRSS [kB])} of this process and every descendant."""
        out = {}
        for pid in (os.getpid(), *descendants(os.getpid())):
            try:
                status = open(f"/proc/{pid}/status").read()
                cmd = open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue  # ended meanwhile
            rss = next((int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS:")), 0)
            out[pid] = (cmd, rss)
        return out

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self.stop.is_set():
            # each process's command line kept once, not once per sample: a simulator's is ~2 kB,
            # and the meter's own growth showed in the process it measures (the manager's)
            sample = {pid: (self._commands.setdefault((pid, cmd), cmd), rss)
                      for pid, (cmd, rss) in self._descendants().items()}
            self.samples.append((time.monotonic() - t0, sample))
            self.own.append((time.monotonic() - t0, allocator_usage()))
            self.stop.wait(self.period)

    def summary(self, after: float = 60.0, every: float = 300.0) -> list[dict]:
        """Per process: RSS [MB] at the first sample after `after` s and at the last, growth [%],
        and the RSS every `every` s (does it keep growing, or settle?)."""
        base = next((s for t, s in self.samples if t >= after), self.samples[0][1])
        last = self.samples[-1][1]
        rows = []
        for pid, (cmd, rss0) in base.items():
            if pid in last and rss0 > 0:
                kind = next((k for needle, k in (("surface sector", "sector"), ("sim-driver", "simulator"),
                                                 (" record ", "recorder")) if needle in cmd), "manager")
                rss1 = last[pid][1]
                marks, series = 0.0, []
                for t, sample in self.samples:
                    if t >= marks and pid in sample:
                        series.append(round(sample[pid][1] / 1024, 1))
                        marks += every
                rows.append({"pid": pid, "kind": kind, "rss_mb_after_1_min": rss0 / 1024, "rss_mb_end": rss1 / 1024,
                             "growth_percent": 100.0 * (rss1 - rss0) / rss0, f"rss_mb_every_{every:g}_s": series})
        return rows

    def own_summary(self, every: float = 300.0) -> dict:
        """This process's (the manager's) allocator every `every` s: glibc's memory in use and its
        free memory held [MB], Python's blocks: which of them a growth of its resident size is."""
        out: dict = {"t_s": [], "malloc_in_use_mb": [], "malloc_free_held_mb": [], "python_blocks": []}
        marks = 0.0
        for t, usage in self.own:
            if t >= marks and usage is not None:
                out["t_s"].append(round(t))
                out["malloc_in_use_mb"].append(round(usage["malloc_in_use"] / 2**20, 1))
                out["malloc_free_held_mb"].append(round(usage["malloc_free_held"] / 2**20, 1))
                out["python_blocks"].append(usage["python_blocks"])
                marks += every
        return out


def _bag_check(bag: Path, start: float, end: float) -> dict:
    """The bag read back by the `mcap` library message by message: messages per topic, what
    rosbag2's metadata.yaml says it holds (the recorder's own count), and in each master's
    joint_states published between `start` and `end` (wall clock [s]) the gaps by publish time: a
    driver publishes them at every status round while moving and every rest period (0.5 s) at
    rest, so a gap of several rounds is a message lost (or a driver that stalled), either way
    what the soak must show does not happen. By receive (log) time the recording has gaps of
    seconds where the recorder fell behind and then took the queued messages in a burst (its lag,
    log minus publish time, reported apart): a late message, not a lost one. Which of the two a
    gap is, the publication sequence numbers say (the recorder stores each message's as its
    MCAP sequence; a joint_states topic has one publisher, its driver): numbers missing between
    the first and the last recorded are messages published and never recorded (`lost`), a gap
    whose numbers run on is a pause of the publisher."""
    import yaml
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    published: dict[str, list[tuple[int, float]]] = {}  # (sequence, publish time) per joint_states topic
    lags: list[float] = []
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    files = [bag / name for name in meta["relative_file_paths"]]  # in recording order (split files)
    for path in files:
        with open(path, "rb") as stream:
            for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
                topic = channel.topic
                counts[topic] = counts.get(topic, 0) + 1
                t = message.publish_time / 1e9
                if topic.endswith("/joint_states"):
                    published.setdefault(topic, []).append((message.sequence, t))
                    if start <= t <= end:
                        lags.append((message.log_time - message.publish_time) / 1e9)
    listed = {e["topic_metadata"]["name"]: e["message_count"] for e in meta["topics_with_message_count"]}
    worst, lost, repeated = {}, {}, 0
    for topic, rows in published.items():  # in publication order: split files may interleave
        rows.sort()
        sequences = [q for q, _ in rows]
        repeated += len(sequences) - len(set(sequences))  # a publisher restarted (or a message twice)
        missing = [(b - a - 1, ta - start) for (a, ta), (b, _) in zip(rows, rows[1:]) if b - a > 1]
        if missing:
            lost[topic] = (sum(n for n, _ in missing), missing[0][1])  # (messages, when the first gap began)
        inside = [(q, t) for q, t in rows if start <= t <= end]
        if len(inside) > 1:  # the longest gap by publish time: (gap, when it began, messages lost in it)
            worst[topic] = max((tb - ta, ta - start, qb - qa - 1) for (qa, ta), (qb, tb) in zip(inside, inside[1:]))
    gaps = sorted(gap for gap, *_ in worst.values())
    lags.sort()
    return {"readable": True, "files": len(files), "messages": sum(counts.values()), "topics": len(counts),
            "metadata_message_count": meta["message_count"],
            # metadata.yaml lists every topic subscribed, those that got no message with count 0
            "metadata_matches_files": {k: v for k, v in listed.items() if v} == counts and
            meta["message_count"] == sum(counts.values()),
            "elevation_messages": counts.get("/surface/elevation", 0),
            "joint_states_topics": len(worst),  # with two or more messages between start and end
            "joint_states_topics_recorded": sum(1 for k in counts if k.endswith("/joint_states")),
            "joint_states_gap_max_s": gaps[-1] if gaps else None,
            "joint_states_gap_p99_s": gaps[int(0.99 * (len(gaps) - 1))] if gaps else None,
            # which masters, and when the gap began [s into the sweep]: beside the faults'
            # `injected_at_s`, a stalled master (and what its stall did to its bus) is told apart
            # from a loss
            "joint_states_gap_worst": sorted(((round(v, 2), k, round(at, 1), n) for k, (v, at, n) in worst.items()),
                                             reverse=True)[:8],
            # published, never recorded: missing publication sequence numbers, over the whole bag
            "joint_states_lost": sum(n for n, _ in lost.values()),
            "joint_states_lost_topics": sorted(((n, k, round(at, 1)) for k, (n, at) in lost.items()), reverse=True)[:8],
            "joint_states_sequence_repeated": repeated,
            "recorder_lag_p50_s": lags[len(lags) // 2] if lags else None,
            "recorder_lag_p99_s": lags[int(0.99 * (len(lags) - 1))] if lags else None,
            "recorder_lag_max_s": lags[-1] if lags else None}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--control-rate", type=float, default=10.0)
    parser.add_argument("--step", type=float, default=1.0, help="[deg] per elevation command")
    parser.add_argument("--fault-every", type=float, default=180.0, help="[s] between injected faults")
    parser.add_argument("--settle-timeout", type=float, default=60.0)
    parser.add_argument("--no-record", dest="record", action="store_false")
    parser.add_argument("--no-realtime", dest="realtime", action="store_false",
                        help="every process at normal priority (default: `surface run`'s SCHED_FIFO priorities)")
    parser.add_argument("--transport", choices=SIM_TRANSPORTS, default="pty", help="the simulated buses (default pty)")
    parser.add_argument("--split", type=float, default=300.0, metavar="S",
                        help="[s] the recorder starts a new file this often (record -d; 0 = one file: its MCAP "
                             "summary, kept in memory until the file closes, grows with the run)")
    args = parser.parse_args()
    if not (args.minutes > 0 and args.control_rate > 0 and args.step > 0 and args.fault_every > 0):
        print("soak_surface: --minutes, --control-rate, --step and --fault-every must be > 0", file=sys.stderr)
        return 2

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
    from std_srvs.srv import Trigger

    from hexapod_msgs_py.names import master_namespace
    from hexapod_ros.nodes.surface_manager_node import build_model
    from hexapod_ros.nodes.surface_sweep import RECORD_ALL, SweepSession
    from hexapod_ros.surface.manager import FAULTED, REACHED

    log = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731 - JSON keeps stdout
    model, cfg = build_model()
    work = tempfile.TemporaryDirectory(prefix="hexapod-soak-")
    workdir = Path(work.name)
    keep_large_blocks_mapped()  # this process is the manager's, as in `surface run`
    release_free_memory_every()
    deployment, deployment_file = write_simulated(workdir, model.n_masters, args.control_rate, args.transport,
                                                  realtime=args.realtime)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    bag = workdir / "bag"
    meter = MemoryMeter()
    host = HostProcesses(deployment, None, deployment_file, env=env)
    recorder = session = None
    result: dict = {"benchmark": "surface_soak", "minutes": args.minutes, "control_rate_hz": args.control_rate,
                    "bag_split_s": args.split if args.record else None, "transport": args.transport,
                    "realtime_priorities": vars(deployment.realtime),
                    "masters": model.n_masters, "buses": len(deployment.buses), "cycles": [], "faults": [],
                    "late_steps_when": []}
    try:
        if args.record:
            recorder = start_recorder(str(bag), RECORD_ALL, env, split_s=args.split,
                                      priority=deployment.realtime.recorder, stdout=sys.stderr)
        host.start()
        session = SweepSession(model, str(write_surface_yaml(workdir, cfg)), [s.name for s in deployment.sectors],
                               [b.name for b in deployment.buses], check=host.check, log=log)
        session.wait_for_masters(300)
        if args.record:
            session.wait_for_recorder(RECORD_ALL, 300)
        freeze_startup_objects()  # as `surface run` does once the surface is up
        meter.thread.start()
        session.m.measuring = True
        t0, wall0 = time.monotonic(), time.time()
        end = t0 + 60.0 * args.minutes
        el, direction, next_fault, k_fault = 15.0, 1.0, t0 + args.fault_every, 7
        pending = None  # (master, injected at) of a fault under way
        late_seen = 0
        while time.monotonic() < end:
            if pending is None and time.monotonic() >= next_fault:
                k = k_fault % model.n_masters
                bus = deployment.bus_of_master()[k]
                sim, index = host.simulator_of(bus.name)
                hexapod_id = bus.ids()[bus.masters.index(k)]
                sim.control(f"fault stall axis=v1 hexapod={hexapod_id} bus={index}")
                pending = (k, time.monotonic(), sim, index, hexapod_id)
                k_fault += 37
            el += direction * args.step
            if not 15.0 <= el <= 90.0:
                direction = -direction
                el += 2 * direction * args.step
            row = session.elevation(el, args.settle_timeout,
                                    frozenset() if pending is None else frozenset({pending[0]}))
            result["cycles"].append(round(row["cycle_s"], 3))
            late_now = session.totals()["late_steps"]
            if late_now > late_seen:  # when they came, to set beside the faults and the bag's splits
                result["late_steps_when"].append([round(time.monotonic() - t0, 1), late_now - late_seen])
                late_seen = late_now
            if not row["all_reached"] and pending is None:
                log(f"{el:.1f} deg: not all reached: {row['not_reached']}")
            if pending is not None:
                k, injected, sim, index, hexapod_id = pending
                states = session.core.states(time.monotonic())
                if states[k] == FAULTED:
                    sim.control(f"clear all hexapod={hexapod_id} bus={index}")
                    client = session.probe.create_client(Trigger, f"{master_namespace(k)}/pose_command/recover")
                    try:
                        session.spin_until(client.service_is_ready, 30)
                        future = client.call_async(Trigger.Request())
                        session.spin_until(future.done, 30)
                        recovered = bool(future.done() and future.result().success)
                    finally:
                        session.probe.destroy_client(client)
                    again = session.elevation(el, args.settle_timeout)
                    result["faults"].append({"master": k, "injected_at_s": round(injected - t0, 1),
                                             "faulted_after_s": round(time.monotonic() - injected, 2),
                                             "recovered": recovered,
                                             "reached_again": session.core.states(time.monotonic())[k] == REACHED,
                                             "all_reached_after": again["all_reached"]})
                    pending, next_fault = None, time.monotonic() + args.fault_every
        result["duration_s"] = time.monotonic() - t0
        wall1 = time.time()
        result.update(session.totals())
        meter.stop.set()
        meter.thread.join(timeout=15)
        result["memory"] = meter.summary()
        result["manager_allocator"] = meter.own_summary(every=60.0)
        result["memory_growth_max_percent"] = max((r["growth_percent"] for r in result["memory"]), default=0.0)
    finally:
        meter.stop.set()
        if session is not None:
            session.close()
        host.stop()
        if recorder is not None:
            stop_process(recorder, timeout=60.0)
    if args.record:
        try:
            result["bag"] = _bag_check(bag, wall0, wall1)
        except Exception as exc:  # noqa: BLE001 - a damaged bag is a result, not a crash
            result["bag"] = {"readable": False, "error": f"{type(exc).__name__}: {exc}"}
    work.cleanup()
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
