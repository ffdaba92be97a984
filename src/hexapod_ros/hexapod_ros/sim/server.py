"""The simulator's front end: one SLCAN adapter per simulated bus, over a pseudo-terminal and/or
TCP on 127.0.0.1, plus one UNIX-socket control channel for fault injection, around one `SimBus`
per bus (single thread, selectors).

Several TCP clients of one bus share it like nodes on a real one: a frame one host sends reaches
the controllers and every other open host. A pseudo-terminal serves one host at a time. Reads
are taken whole: every complete line of a read is parsed in one batch (protocol.slcan) and the
bus's answer to a status round is one write per host, so one process keeps up with full buses.

Each pseudo-terminal given a `link` is published for the drivers' channel guard
(driver.channel_guard): `LINK.owner` names the device and stays locked while this process runs.
"""
from __future__ import annotations

import json
import logging
import os
import selectors
import socket
import time
import tty
from pathlib import Path

from hexapod_ros.driver.channel_guard import owner_path, publish_owner
from hexapod_ros.protocol.frames import FrameArray
from hexapod_ros.protocol.slcan import format_frames, parse_lines
from hexapod_ros.sim.bus import SimBus
from hexapod_ros.sim.slcan import ERROR, AdapterChannel

log = logging.getLogger("hexapod_ros.sim")

#: Longest incomplete line a host may leave before the adapter discards its buffer [bytes].
MAX_LINE = 160
#: Output waiting for a slow host beyond which whole lines are dropped [bytes]: ~2 000 lines,
#: 0.3 s of a full 1 Mbit/s bus, about what a USB adapter or a SocketCAN receive queue holds. A
#: deeper queue would hand a host that fell behind statuses seconds old as if they were new.
MAX_BACKLOG = 1 << 16


class _Host:
    """One SLCAN host connection (the pty master or a TCP client) of one bus.

    Output the host cannot take at once (a pty holds ~4 kB) waits in `backlog` and is written
    when the descriptor is writable again; past `MAX_BACKLOG` bytes whole lines are dropped (a
    host that does not read loses frames, the bus never stalls), never a part of a line."""

    def __init__(self, name: str, fd: int, sock: socket.socket | None = None) -> None:
        self.name = name
        self.fd = fd
        self.sock = sock
        self.channel = AdapterChannel()
        self.pending = b""
        self.backlog = bytearray()
        self.tx_dropped = 0  # lines dropped because the host did not read

    def _write_now(self, data) -> int:
        try:
            return self.sock.send(data) if self.sock is not None else os.write(self.fd, data)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError:
            return -1

    def write(self, data: bytes) -> bool:
        """Queue `data` (whole lines) and write what the descriptor takes; True if a backlog remains."""
        if self.backlog:
            if len(self.backlog) + len(data) > MAX_BACKLOG:
                self.tx_dropped += data.count(b"\r") + data.count(b"\a")
                return True
            self.backlog += data
            return True
        written = self._write_now(data)
        if written < 0:
            self.tx_dropped += data.count(b"\r")
            return False
        if written < len(data):
            self.backlog += data[written:]
        return bool(self.backlog)

    def flush(self) -> bool:
        """Write more of the backlog; True if some remains."""
        if not self.backlog:
            return False
        written = self._write_now(bytes(self.backlog))
        if written < 0:
            self.tx_dropped += self.backlog.count(b"\r")
            self.backlog.clear()
            return False
        del self.backlog[:written]
        return bool(self.backlog)

    def read(self) -> bytes:
        """Bytes available; b'' at end of stream (TCP client gone). The simulator holds the pty's
        slave open itself, so the master never reports EIO when a host closes it."""
        if self.sock is not None:
            return self.sock.recv(65536)
        return os.read(self.fd, 65536)


class _Endpoint:
    """The adapter of one bus: its hosts, its pty, its TCP listener."""

    def __init__(self, index: int, bus: SimBus) -> None:
        self.index = index
        self.bus = bus
        self.hosts: list[_Host] = []
        self.pty_host: _Host | None = None
        self.pty_slave: int | None = None
        self.pty_path: str | None = None
        self.link: Path | None = None
        self.owner_fd: int | None = None
        self.listener: socket.socket | None = None
        self.channels: list[str] = []


class SlcanServer:
    """Serve `buses` (one SimBus, or a list), each on a pty (`pty=True`, at `links[k]` if given)
    and/or TCP (`tcp_port`: 0 = any free port per bus; P = ports P, P+1, ...) on 127.0.0.1."""

    def __init__(self, buses, pty: bool = True, tcp_port: int | None = None, link=None, control_path=None,
                 links=None) -> None:
        buses = list(buses) if isinstance(buses, (list, tuple)) else [buses]
        if not pty and tcp_port is None:
            raise ValueError("serve at least one of a pty and a TCP port")
        if links is None:
            links = [link] if link is not None else []
        if links and len(links) != len(buses):
            raise ValueError(f"{len(links)} link(s) for {len(buses)} bus(es)")
        self.buses = buses
        self.selector = selectors.DefaultSelector()
        self.endpoints = [_Endpoint(k, b) for k, b in enumerate(buses)]
        self.control_path = Path(control_path) if control_path else None
        self._control: socket.socket | None = None
        self._control_buffers: dict[socket.socket, bytearray] = {}
        self.stopping = False
        for k, endpoint in enumerate(self.endpoints):
            if pty:
                self._open_pty(endpoint, Path(links[k]) if links else None)
            if tcp_port is not None:
                self._open_tcp(endpoint, 0 if tcp_port == 0 else tcp_port + k)
        if self.control_path is not None:
            self._open_control()

    @property
    def bus(self) -> SimBus:
        """The first bus (the one-bus simulator)."""
        return self.buses[0]

    @property
    def channels(self) -> list[str]:
        """Every channel, bus by bus (a bus's pty or link first, then its TCP URL)."""
        return [c for e in self.endpoints for c in e.channels]

    # -- endpoints -----------------------------------------------------------------------------
    def _open_pty(self, endpoint: _Endpoint, link: Path | None) -> None:
        master, slave = os.openpty()
        # Raw mode (no echo, no CR->NL translation) before any host opens it, and the simulator
        # keeps the slave open so that the settings persist between hosts and reads never EIO.
        tty.setraw(slave)
        os.set_blocking(master, False)
        endpoint.pty_slave = slave
        endpoint.pty_path = os.ttyname(slave)
        host = _Host(f"pty {endpoint.pty_path}", master)
        endpoint.pty_host = host
        endpoint.hosts.append(host)
        self.selector.register(master, selectors.EVENT_READ, ("host", (endpoint, host)))
        if link is not None:
            tmp = link.with_name(f".{link.name}.{os.getpid()}")
            if tmp.is_symlink() or tmp.exists():
                tmp.unlink()
            os.symlink(endpoint.pty_path, tmp)
            os.replace(tmp, link)
            endpoint.link = link
            endpoint.owner_fd = publish_owner(link, endpoint.pty_path)
            endpoint.channels.append(str(link))
        else:
            endpoint.channels.append(endpoint.pty_path)

    def _open_tcp(self, endpoint: _Endpoint, port: int) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", port))  # loopback only, by design
        listener.listen(16)
        listener.setblocking(False)
        endpoint.listener = listener
        self.selector.register(listener, selectors.EVENT_READ, ("listen", endpoint))
        endpoint.channels.append(f"socket://127.0.0.1:{listener.getsockname()[1]}")

    def _open_control(self) -> None:
        path = self.control_path
        if path.exists() or path.is_symlink():
            path.unlink()
        control = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        control.bind(str(path))
        control.listen(8)
        control.setblocking(False)
        self._control = control
        self.selector.register(control, selectors.EVENT_READ, ("control-listen", None))

    # -- loop ----------------------------------------------------------------------------------
    def run(self) -> None:
        """Serve until `stop()` (or a signal handler setting `stopping`)."""
        try:
            while not self.stopping:
                now = time.monotonic()
                deadline = min(b.next_deadline() for b in self.buses)
                for key, events in self.selector.select(min(max(0.0, deadline - now), 0.05)):
                    if events & selectors.EVENT_WRITE and key.data[0] == "host":
                        endpoint, host = key.data[1]
                        if not host.flush():
                            self._watch(endpoint, host, False)
                        if not events & selectors.EVENT_READ:
                            continue
                    self._dispatch(*key.data, key.fileobj)
                now = time.monotonic()
                for endpoint in self.endpoints:
                    if endpoint.bus.next_deadline() <= now or endpoint.bus.raw_lines:
                        self._send(endpoint, endpoint.bus.poll(now))
        finally:
            self.close()

    def stop(self) -> None:
        self.stopping = True

    def _dispatch(self, kind: str, data, fileobj) -> None:
        if kind == "host":
            self._read_host(*data)
        elif kind == "listen":
            endpoint = data
            try:
                sock, addr = endpoint.listener.accept()
            except BlockingIOError:
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            new = _Host(f"tcp {addr[0]}:{addr[1]}", sock.fileno(), sock)
            endpoint.hosts.append(new)
            self.selector.register(sock, selectors.EVENT_READ, ("host", (endpoint, new)))
            log.info("bus %d: host connected: %s", endpoint.index, new.name)
        elif kind == "control-listen":
            try:
                sock, _ = self._control.accept()
            except BlockingIOError:
                return
            sock.setblocking(False)
            self._control_buffers[sock] = bytearray()
            self.selector.register(sock, selectors.EVENT_READ, ("control", None))
        elif kind == "control":
            self._read_control(fileobj)

    def _read_host(self, endpoint: _Endpoint, host: _Host) -> None:
        try:
            data = host.read()
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop_host(endpoint, host)
            return
        # SLCAN lines end in CR; a stray LF (a terminal user) is not part of any command
        read = parse_lines(host.pending + data.replace(b"\n", b""))
        host.pending = read.rest
        if len(host.pending) > MAX_LINE:
            host.pending = b""
            self._write(endpoint, host, ERROR)
        replies = b""
        for line in read.other_lines:  # adapter commands (O, C, S8, V, ...): answered in order
            reply, _ = host.channel.handle_line(line.rstrip(b"\r\a").decode("ascii", errors="replace"))
            replies += reply
        replies += ERROR * len(read.bad_lines)
        frames = read.frames
        if len(frames) and (not host.channel.is_open or host.channel.listen_only):
            replies += ERROR * len(frames)
            frames = frames.select(slice(0, 0))
        if replies:
            self._write(endpoint, host, replies)
        if not len(frames):
            return
        others = [h for h in endpoint.hosts if h is not host and h.channel.is_open]
        if others:  # the other hosts on the bus see the frames too, as the controllers do: first
            raw = format_frames(frames)
            for other in others:
                self._write(endpoint, other, raw)
        endpoint.bus.receive(frames, time.monotonic())

    def _write(self, endpoint: _Endpoint, host: _Host, data: bytes) -> None:
        """Write to a host; watch its descriptor for writability while output waits."""
        if host.write(data):
            self._watch(endpoint, host, True)

    def _watch(self, endpoint: _Endpoint, host: _Host, writable: bool) -> None:
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if writable else 0)
        target = host.sock if host.sock is not None else host.fd
        try:
            self.selector.modify(target, events, ("host", (endpoint, host)))
        except (KeyError, ValueError):
            pass

    def _drop_host(self, endpoint: _Endpoint, host: _Host) -> None:
        if host is endpoint.pty_host:
            return
        log.info("bus %d: host disconnected: %s", endpoint.index, host.name)
        try:
            self.selector.unregister(host.sock)
        except (KeyError, ValueError):
            pass
        host.sock.close()
        endpoint.hosts.remove(host)

    def _send(self, endpoint: _Endpoint, frames) -> None:
        raw = endpoint.bus.raw_lines
        if not len(frames) and not raw:
            return
        data = (format_frames(frames) if len(frames) else b"") + b"".join(raw)
        raw.clear()
        for host in endpoint.hosts:
            if host.channel.is_open:
                self._write(endpoint, host, data)

    # -- control channel -----------------------------------------------------------------------
    def control(self, text: str) -> str:
        """One control line: the bus's language (sim/bus.py), `bus=K` choosing the bus (default
        0), plus `hosts` (who is connected) and `buses` (the buses and their hexapods)."""
        words = text.split()
        bus_word = next((w for w in words if w.startswith("bus=")), None)
        k = 0
        if bus_word is not None:
            words.remove(bus_word)
            try:
                k = int(bus_word[4:])
            except ValueError:
                return f"error {bus_word!r}: bus=K with K an integer"
            if not 0 <= k < len(self.endpoints):
                return f"error bus {k} is not simulated here ({len(self.endpoints)} bus(es))"
        endpoint = self.endpoints[k]
        if words[:1] == ["hosts"]:
            return "ok " + json.dumps([{"name": h.name, "open": h.channel.is_open, "tx_dropped": h.tx_dropped}
                                       for h in endpoint.hosts])
        if words[:1] == ["buses"]:
            return "ok " + json.dumps([{"bus": e.index, "channels": e.channels, "hexapods": e.bus.ids.tolist()}
                                       for e in self.endpoints])
        reply = endpoint.bus.control(" ".join(words), time.monotonic())
        self._send(endpoint, FrameArray.empty())  # injected raw lines go out at once
        return reply

    def _read_control(self, sock: socket.socket) -> None:
        try:
            data = sock.recv(4096)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self.selector.unregister(sock)
            self._control_buffers.pop(sock, None)
            sock.close()
            return
        buffer = self._control_buffers[sock]
        buffer.extend(data)
        while b"\n" in buffer:
            line, _, rest = bytes(buffer).partition(b"\n")
            buffer[:] = rest
            text = line.decode("utf-8", errors="replace").strip()
            reply = self.control(text)
            log.info("control: %s -> %s", text, reply[:120])
            try:
                sock.setblocking(True)
                sock.sendall(reply.encode() + b"\n")
                sock.setblocking(False)
            except OSError:
                pass

    def close(self) -> None:
        """Close every endpoint; remove the links, owner records and control socket created here."""
        for key in list(self.selector.get_map().values()):
            try:
                self.selector.unregister(key.fileobj)
            except (KeyError, ValueError):
                pass
        for endpoint in self.endpoints:
            for host in list(endpoint.hosts):
                if host.sock is not None:
                    host.sock.close()
            if endpoint.pty_host is not None:
                os.close(endpoint.pty_host.fd)
                os.close(endpoint.pty_slave)
                endpoint.pty_host = None
                link = endpoint.link
                if link is not None and link.is_symlink() and os.readlink(link) == endpoint.pty_path:
                    link.unlink()
                if endpoint.owner_fd is not None:
                    record = owner_path(link)
                    try:
                        if record.exists():
                            record.unlink()
                    except OSError:
                        pass
                    os.close(endpoint.owner_fd)
                    endpoint.owner_fd = None
            endpoint.hosts.clear()
            if endpoint.listener is not None:
                endpoint.listener.close()
                endpoint.listener = None
        for sock in list(self._control_buffers):
            sock.close()
        self._control_buffers.clear()
        if self._control is not None:
            self._control.close()
            if self.control_path.exists():
                self.control_path.unlink()
            self._control = None
        self.selector.close()


def send_control(path: str | Path, line: str, timeout: float = 5.0) -> str:
    """Send one control line to a running simulator; returns its reply ('ok ...' / 'error ...')."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(timeout)
        sock.connect(str(path))
        sock.sendall(line.strip().encode() + b"\n")
        reply = bytearray()
        while not reply.endswith(b"\n"):
            chunk = sock.recv(65536)
            if not chunk:
                break
            reply.extend(chunk)
    return reply.decode().strip()
