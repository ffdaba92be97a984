"""Protocol layer throughput (frames/s) on this machine, printed as JSON: cantools per frame vs
the compiled codec per frame vs the batch codec; SLCAN lines by python-can's slcan vs the batch
forms; and reading SLCAN from a real pseudo-terminal with python-can's `slcanBus.recv()` vs the
bulk bus's `recv_batch()`.

    .venv/bin/python benchmarks/bench_protocol.py [--batch 1000] [--quick]

The surface at 10 Hz moves ~10,000 command frames/s and ~16,000 status/heartbeat frames/s
through the drivers and simulators on two cores: each per-frame figure below says how much of
a core that costs. Every figure is the best of several repeats of the process's CPU time (the
least disturbed by the other load on a shared machine).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
import tty
from queue import SimpleQueue

import can
import numpy as np
from can.interfaces.slcan import slcanBus

from hexapod_ros.protocol import AxisState, AxisStatus, Fault, StepperCodec
from hexapod_ros.protocol.codec import load_database
from hexapod_ros.protocol.frames import FrameArray
from hexapod_ros.protocol.slcan import _format_arrays, _format_rows, _parse_arrays, _parse_rows, format_frames, parse_lines


def best_of(fn, repeats: int) -> float:
    """The least CPU time [s] of `repeats` calls of `fn`: on a shared machine the process's own CPU
    time is the cost of the work; wall time also counts waiting for a core."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


class _MemorySerial:
    """An in-memory pyserial port: python-can's slcan line code without any I/O cost."""

    def __init__(self, incoming: bytes = b"") -> None:
        self.incoming, self.pos, self.write_timeout = incoming, 0, None

    def write(self, data: bytes) -> int:
        return len(data)

    def flush(self) -> None:
        pass

    @property
    def in_waiting(self) -> int:
        return len(self.incoming) - self.pos

    def read(self, size: int = 1) -> bytes:
        out = self.incoming[self.pos:self.pos + size]
        self.pos += len(out)
        return out


def _memory_bus(incoming: bytes = b"") -> slcanBus:
    bus = slcanBus.__new__(slcanBus)
    bus.serialPortOrig, bus._buffer, bus._queue = _MemorySerial(incoming), bytearray(), SimpleQueue()
    return bus


def _statuses(codec: StepperCodec, n: int) -> tuple[FrameArray, list[can.Message], list[AxisStatus]]:
    rng = np.random.default_rng(0)
    hexapods, axes = rng.integers(1, 32, n), rng.integers(0, 6, n)
    steps, state = rng.integers(-100_000, 100_000, n), rng.integers(0, 6, n)
    frames = codec.encode_axis_statuses(hexapods, axes, steps, state, True, True, False, False, 0, 7, 9)
    payloads = [AxisStatus(int(s), AxisState(int(q)), True, True, False, False, Fault.NONE, 7, 9)
                for s, q in zip(steps, state)]
    return frames, frames.to_messages(), payloads


def bench_codec(n: int, repeats: int) -> dict:
    codec = StepperCodec()
    template = load_database().get_message_by_name("AxisStatus")
    frames, messages, payloads = _statuses(codec, n)
    ids = frames.ids.tolist()

    def cantools_encode():  # what the codec did before: cantools strict encode + a Message per frame
        for ident, p in zip(ids, payloads):
            data = template.encode({"ActualSteps": p.actual_steps, "State": int(p.state), "Homed": 1, "Enabled": 1,
                                    "LimitLow": 0, "LimitHigh": 0, "FaultStall": 0, "FaultLimit": 0, "FaultReset": 0,
                                    "FaultEStop": 0, "FaultCommand": 0, "SequenceEcho": 7, "StatusCounter": 9},
                                   strict=True)
            can.Message(arbitration_id=ident, data=data, is_extended_id=False)

    def cantools_decode():  # cantools' own per-frame decode: raw signal values only, no typed payload
        for m in messages:
            template.decode(bytes(m.data), decode_choices=False, scaling=False)

    rng = np.random.default_rng(1)
    h, a = rng.integers(1, 32, n), rng.integers(0, 6, n)
    steps, state = rng.integers(-100_000, 100_000, n), rng.integers(0, 6, n)
    results = {
        "encode_cantools_per_frame_with_message": n / best_of(cantools_encode, repeats),
        "encode_codec_per_frame": n / best_of(lambda: [codec.encode_status(int(x), int(y), p)
                                                       for x, y, p in zip(h, a, payloads)], repeats),
        "encode_batch": n / best_of(lambda: codec.encode_axis_statuses(h, a, steps, state, True, True, False, False,
                                                                       0, 7, 9), repeats),
        "decode_cantools_per_frame_signals_only": n / best_of(cantools_decode, repeats),
        "decode_codec_per_frame_typed_payload": n / best_of(lambda: [codec.decode(m) for m in messages], repeats),
        "decode_batch": n / best_of(lambda: codec.decode_frames(frames), repeats),
    }
    return {k: round(v) for k, v in results.items()}


def bench_slcan(n: int, repeats: int) -> dict:
    codec = StepperCodec()
    frames, messages, _ = _statuses(codec, n)
    lines = format_frames(frames)

    def python_can_format():
        bus = _memory_bus()
        for m in messages:
            bus.send(m)

    def python_can_parse():
        bus = _memory_bus(lines)
        for _ in range(n):
            bus._recv_internal(0)

    results = {
        "format_python_can_per_frame": n / best_of(python_can_format, repeats),
        "format_batch": n / best_of(lambda: format_frames(frames), repeats),
        "parse_python_can_per_frame_in_memory": n / best_of(python_can_parse, repeats),
        "parse_batch": n / best_of(lambda: parse_lines(lines), repeats),
    }
    return {k: round(v) for k, v in results.items()}


def bench_slcan_small(repeats: int) -> dict:
    """Microseconds per call of the two forms of the SLCAN line code on small batches (one
    hexapod's six frames up to a few hexapods'): where `slcan.SMALL_READ` / `SMALL_BATCH` switch."""
    codec = StepperCodec()
    out = {}
    calls = 200
    for n in (6, 12, 24, 48, 64, 96):
        frames, _, _ = _statuses(codec, n)
        lines = format_frames(frames)
        us = {name: round(best_of(lambda f=f, a=a: [f(*a) for _ in range(calls)], repeats) / calls * 1e6, 1)
              for name, f, a in (("parse_rows_us", _parse_rows, (lines, 0.0)), ("parse_arrays_us", _parse_arrays, (lines, 0.0)),
                                 ("format_rows_us", _format_rows, (frames,)), ("format_arrays_us", _format_arrays, (frames,)))}
        out[str(n)] = {"bytes": len(lines), **us}
    return out


_WRITER = """
import os, sys
fd, total = int(sys.argv[1]), int(sys.argv[2])
chunk = sys.stdin.buffer.read()
sent = 0
while sent < total:
    try:
        sent += os.write(fd, chunk)
    except OSError:
        break
"""


def bench_pty(n: int) -> dict:
    """Reading SLCAN lines from a real pty fed by another process: python-can's slcanBus.recv()
    vs BulkSlcanBus.recv_batch(); frames/s and the reader's CPU per frame."""
    from hexapod_ros.driver.transport import BulkSlcanBus

    codec = StepperCodec()
    frames, _, _ = _statuses(codec, 1000)
    chunk = format_frames(frames)
    results = {}
    for name, cls in (("python_can_slcan_recv", slcanBus), ("bulk_slcan_recv_batch", BulkSlcanBus)):
        master, slave = os.openpty()
        tty.setraw(master)
        path = os.ttyname(slave)
        os.close(slave)
        bus = cls(channel=path, sleep_after_open=0, timeout=0.01)
        writer = subprocess.Popen([sys.executable, "-c", _WRITER, str(master), str(len(chunk) * (n // 1000))],
                                  stdin=subprocess.PIPE, pass_fds=[master])
        try:
            writer.stdin.write(chunk)
            writer.stdin.close()
            got, t0, c0 = 0, time.perf_counter(), time.process_time()
            while got < n:
                if cls is slcanBus:
                    got += bus.recv(timeout=1.0) is not None
                else:
                    got += len(bus.recv_batch(1.0))
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            results[name] = {"frames_per_s": round(got / wall), "reader_cpu_us_per_frame": round(cpu / got * 1e6, 2)}
        finally:
            try:
                writer.wait(timeout=10)  # it has written everything once the reader has read it all
            except subprocess.TimeoutExpired:
                writer.kill()  # our own child, by its pid
                writer.wait()
            os.close(master)
            try:
                bus.shutdown()
            except can.CanError:
                pass  # the pty is gone already
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1000, help="frames per batch (default 1000)")
    parser.add_argument("--quick", action="store_true", help="fewer repeats and frames (a smoke run)")
    args = parser.parse_args()
    repeats = 3 if args.quick else 7
    out = {
        "machine": {"python": platform.python_version(), "processor": platform.machine(), "cpus": os.cpu_count(),
                    "load_average": [round(x, 2) for x in os.getloadavg()]},
        "batch_frames": args.batch,
        "unit": "frames per CPU second of this process, best of the repeats (AxisStatus frames, 8 bytes); "
                "pty_read: frames per wall second and the reader's CPU per frame",
        "codec": bench_codec(args.batch, repeats),
        "slcan_lines": bench_slcan(args.batch, repeats),
        "slcan_small_batches": bench_slcan_small(repeats),
        "pty_read": bench_pty(20_000 if args.quick else 100_000),  # a multiple of 1000
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
