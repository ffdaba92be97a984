"""The simulator's front end: SLCAN over a pseudo-terminal and/or TCP on 127.0.0.1, plus a
UNIX-socket control channel for fault injection, around one `SimBus` (single thread, selectors).

Several TCP clients share the bus like nodes on a real one: a frame one host sends reaches the
controllers and every other open host. The pseudo-terminal serves one host at a time.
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

import can

from hexapod_ros.sim.bus import SimBus
from hexapod_ros.sim.slcan import AdapterChannel, format_frame

log = logging.getLogger("hexapod_ros.sim")

#: Longest line a host may send before the adapter discards its buffer [bytes].
MAX_LINE = 64


class _Host:
    """One SLCAN host connection (the pty master or a TCP client)."""

    def __init__(self, name: str, fd: int, sock: socket.socket | None = None) -> None:
        self.name = name
        self.fd = fd
        self.sock = sock
        self.channel = AdapterChannel()
        self.buffer = bytearray()
        self.tx_dropped = 0

    def write(self, data: bytes) -> None:
        """Non-blocking write; a host that does not read loses frames instead of stalling the bus."""
        try:
            written = self.sock.send(data) if self.sock is not None else os.write(self.fd, data)
        except (BlockingIOError, InterruptedError):
            self.tx_dropped += 1
            return
        if written < len(data):
            self.tx_dropped += 1

    def read(self) -> bytes:
        """Bytes available; b'' at end of stream (TCP client gone). The simulator holds the pty's
        slave open itself, so the master never reports EIO when a host closes it."""
        if self.sock is not None:
            return self.sock.recv(4096)
        return os.read(self.fd, 4096)


class SlcanServer:
    """Serve `bus` over a pty (`pty=True`) and/or TCP `tcp_port` (0 = any free port) on 127.0.0.1."""

    def __init__(self, bus: SimBus, pty: bool = True, tcp_port: int | None = None,
                 link: str | Path | None = None, control_path: str | Path | None = None) -> None:
        if not pty and tcp_port is None:
            raise ValueError("serve at least one of a pty and a TCP port")
        self.bus = bus
        self.selector = selectors.DefaultSelector()
        self.hosts: list[_Host] = []
        self.channels: list[str] = []
        self.pty_path: str | None = None
        self.link = Path(link) if link else None
        self.control_path = Path(control_path) if control_path else None
        self._pty_host: _Host | None = None
        self._pty_slave: int | None = None
        self._listener: socket.socket | None = None
        self._control: socket.socket | None = None
        self._control_buffers: dict[socket.socket, bytearray] = {}
        self.stopping = False
        if pty:
            self._open_pty()
        if tcp_port is not None:
            self._open_tcp(tcp_port)
        if self.control_path is not None:
            self._open_control()

    # -- endpoints -----------------------------------------------------------------------------
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        # Raw mode (no echo, no CR->NL translation) before any host opens it, and the simulator
        # keeps the slave open so that the settings persist between hosts and reads never EIO.
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._pty_slave = slave
        self.pty_path = os.ttyname(slave)
        host = _Host(f"pty {self.pty_path}", master)
        self._pty_host = host
        self.hosts.append(host)
        self.selector.register(master, selectors.EVENT_READ, ("host", host))
        if self.link is not None:
            tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}")
            if tmp.is_symlink() or tmp.exists():
                tmp.unlink()
            os.symlink(self.pty_path, tmp)
            os.replace(tmp, self.link)
            self.channels.append(str(self.link))
        else:
            self.channels.append(self.pty_path)

    def _open_tcp(self, port: int) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", port))  # loopback only, by design
        listener.listen(16)
        listener.setblocking(False)
        self._listener = listener
        self.selector.register(listener, selectors.EVENT_READ, ("listen", None))
        self.channels.append(f"socket://127.0.0.1:{listener.getsockname()[1]}")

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
                timeout = min(max(0.0, self.bus.next_deadline() - now), 0.05)
                for key, _ in self.selector.select(timeout):
                    self._dispatch(*key.data, key.fileobj)
                self._send(self.bus.poll(time.monotonic()))
        finally:
            self.close()

    def stop(self) -> None:
        self.stopping = True

    def _dispatch(self, kind: str, host, fileobj) -> None:
        if kind == "host":
            self._read_host(host)
        elif kind == "listen":
            try:
                sock, addr = self._listener.accept()
            except BlockingIOError:
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            new = _Host(f"tcp {addr[0]}:{addr[1]}", sock.fileno(), sock)
            self.hosts.append(new)
            self.selector.register(sock, selectors.EVENT_READ, ("host", new))
            log.info("host connected: %s", new.name)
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

    def _read_host(self, host: _Host) -> None:
        try:
            data = host.read()
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop_host(host)
            return
        # SLCAN lines end in CR; a stray LF (a terminal user) is not part of any command
        host.buffer.extend(data.replace(b"\n", b""))
        while True:
            cut = host.buffer.find(b"\r")
            if cut < 0:
                if len(host.buffer) > MAX_LINE:
                    host.buffer.clear()
                    host.write(b"\a")
                break
            line = bytes(host.buffer[:cut]).decode("ascii", errors="replace")
            del host.buffer[:cut + 1]
            reply, frame = host.channel.handle_line(line)
            if reply:
                host.write(reply)
            if frame is not None:
                self.bus.receive(frame, time.monotonic())
                # the other hosts on the bus see the frame too
                line_bytes = format_frame(frame)
                for other in self.hosts:
                    if other is not host and other.channel.is_open:
                        other.write(line_bytes)

    def _drop_host(self, host: _Host) -> None:
        if host is self._pty_host:
            return
        log.info("host disconnected: %s", host.name)
        try:
            self.selector.unregister(host.sock)
        except (KeyError, ValueError):
            pass
        host.sock.close()
        self.hosts.remove(host)

    def _send(self, frames: list[can.Message]) -> None:
        raw = self.bus.raw_lines
        if not frames and not raw:
            return
        data = b"".join(format_frame(m) for m in frames) + b"".join(raw)
        raw.clear()
        for host in self.hosts:
            if host.channel.is_open:
                host.write(data)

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
            if text == "hosts":  # the front end's own state: who is connected, whose channel is open
                reply = "ok " + json.dumps([{"name": h.name, "open": h.channel.is_open, "tx_dropped": h.tx_dropped}
                                            for h in self.hosts])
            else:
                reply = self.bus.control(text, time.monotonic())
            log.info("control: %s -> %s", text, reply[:120])
            try:
                sock.setblocking(True)
                sock.sendall(reply.encode() + b"\n")
                sock.setblocking(False)
            except OSError:
                pass
            self._send([])  # injected raw lines go out at once

    def close(self) -> None:
        """Close every endpoint; remove the link and control socket this server created."""
        for key in list(self.selector.get_map().values()):
            try:
                self.selector.unregister(key.fileobj)
            except (KeyError, ValueError):
                pass
        for host in list(self.hosts):
            if host.sock is not None:
                host.sock.close()
        for sock in list(self._control_buffers):
            sock.close()
        self._control_buffers.clear()
        if self._pty_host is not None:
            os.close(self._pty_host.fd)
            os.close(self._pty_slave)
            self._pty_host = None
            if self.link is not None and self.link.is_symlink() and os.readlink(self.link) == self.pty_path:
                self.link.unlink()
        self.hosts.clear()
        for sock in (self._listener, self._control):
            if sock is not None:
                sock.close()
        if self._control is not None and self.control_path.exists():
            self.control_path.unlink()
        self._listener = self._control = None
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
