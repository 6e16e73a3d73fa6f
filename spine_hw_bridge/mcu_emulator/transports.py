"""Transports: the firmware on a pseudo-terminal or a TCP port.

Part of :mod:`spine_hw_bridge.mcu_emulator` (its docstring describes the whole emulator)."""

from __future__ import annotations

import errno
import fcntl
import os
import socket
import struct
import termios
import time
import tty

from spine_hw_bridge.mcu_emulator.settings import TX_BUFFER_LIMIT


class _TxBuffer:
    """Unwritten outgoing bytes, bounded: when over :data:`TX_BUFFER_LIMIT`, whole frames are
    dropped from the front (``overflow_frames``)."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.overflow_frames = 0

    def add(self, data: bytes) -> None:
        self.data += data
        while len(self.data) > TX_BUFFER_LIMIT:
            end = self.data.find(0)
            self.overflow_frames += 1
            del self.data[:end + 1 if end >= 0 else len(self.data)]

    def clear(self) -> None:
        self.data.clear()


def _unread_bytes(fd: int) -> int:
    """Bytes waiting to be read on terminal ``fd`` (``TIOCINQ``)."""
    return struct.unpack('i', fcntl.ioctl(fd, termios.TIOCINQ, b'\0' * 4))[0]


class PtyTransport:
    """A pseudo-terminal: the emulator holds the master, a client opens the slave path.

    The slave is set to raw mode and closed again, so a read of the master returns EIO while
    no client has the slave open (``connected`` False: output is discarded, nothing piles up
    for a later client). When a client appears a lone 0x00 is sent first (§2).

    Args:
        link: optional symlink path pointed at the slave (replaced atomically; removed at
            close).
    """

    def __init__(self, link: str | None = None) -> None:
        self.link = link
        self.master: int | None = None
        self.path = ''
        self.connected = False
        self.connections = 0
        self.tx = _TxBuffer()

    @property
    def address(self) -> str:
        return self.path

    def open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)
        flags = fcntl.fcntl(master, fcntl.F_GETFL)
        fcntl.fcntl(master, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        self.master = master
        self.connected = False
        if self.link:
            tmp = f'{self.link}.tmp{os.getpid()}'
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(self.path, tmp)
            os.replace(tmp, self.link)

    def read_fds(self) -> list[int]:
        """Descriptors to wait on (none while disconnected: a hung-up master is always
        readable)."""
        return [self.master] if self.master is not None and self.connected else []

    def read(self) -> bytes:
        """Non-blocking read; updates ``connected``."""
        if self.master is None:
            return b''
        try:
            data = os.read(self.master, 4096)
        except BlockingIOError:
            data = b''
        except OSError as error:
            if error.errno != errno.EIO:
                raise
            self._set_connected(False)
            return b''
        self._set_connected(True)
        return data

    def _set_connected(self, connected: bool) -> None:
        if connected and not self.connected:
            self.connections += 1
            self.tx.clear()
            self.tx.add(b'\x00')
        elif not connected:
            self.tx.clear()
        self.connected = connected

    def write(self, data: bytes) -> None:
        """Queue and write as much as the pty takes now."""
        if self.master is None or not self.connected:
            return
        self.tx.add(data)
        try:
            written = os.write(self.master, bytes(self.tx.data))
        except BlockingIOError:
            return
        except OSError as error:
            if error.errno != errno.EIO:
                raise
            self._set_connected(False)
            return
        del self.tx.data[:written]

    def flush(self, deadline: float) -> None:
        """Write what is queued and wait until the client has read it all (or has gone), at
        most until ``deadline`` (monotonic s)."""
        if self.master is None or not self.connected:
            return
        try:
            slave = os.open(self.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return
        try:
            while time.monotonic() < deadline:
                self.read()  # keeps the client's writes flowing; notices a hang-up
                self.write(b'')
                if not self.connected or (not self.tx.data and _unread_bytes(slave) == 0):
                    return
                time.sleep(0.002)
        finally:
            os.close(slave)

    def close(self) -> None:
        if self.master is not None:
            os.close(self.master)
            self.master = None
        self.connected = False
        if self.link and os.path.islink(self.link):
            os.unlink(self.link)


class TcpTransport:
    """TCP server on 127.0.0.1:``port`` (pyserial ``socket://127.0.0.1:PORT``), one client at a
    time: a second client is accepted and closed at once.

    Args:
        port: TCP port (0 = any free port; see ``port`` after :meth:`open`).
    """

    def __init__(self, port: int) -> None:
        self.port = port
        self.server: socket.socket | None = None
        self.client: socket.socket | None = None
        self.connections = 0
        self.rejected = 0
        self.tx = _TxBuffer()

    @property
    def address(self) -> str:
        return f'tcp://127.0.0.1:{self.port}'

    @property
    def connected(self) -> bool:
        return self.client is not None

    def open(self) -> None:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind(('127.0.0.1', self.port))
        server.listen(1)
        server.setblocking(False)
        self.port = server.getsockname()[1]
        self.server = server

    def read_fds(self) -> list[int]:
        fds = [self.server.fileno()] if self.server is not None else []
        return fds + ([self.client.fileno()] if self.client is not None else [])

    def _accept(self) -> None:
        if self.server is None:
            return
        while True:
            try:
                conn, _ = self.server.accept()
            except (BlockingIOError, InterruptedError):
                return
            if self.client is not None:
                conn.close()
                self.rejected += 1
                continue
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.client = conn
            self.connections += 1
            self.tx.clear()
            self.tx.add(b'\x00')

    def read(self) -> bytes:
        self._accept()
        if self.client is None:
            return b''
        try:
            data = self.client.recv(4096)
        except BlockingIOError:
            return b''
        except OSError:
            data = b''
        if not data:
            self._drop_client()
        return data

    def _drop_client(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        self.tx.clear()

    def write(self, data: bytes) -> None:
        if self.client is None:
            return
        self.tx.add(data)
        try:
            sent = self.client.send(bytes(self.tx.data))
        except BlockingIOError:
            return
        except OSError:
            self._drop_client()
            return
        del self.tx.data[:sent]

    def flush(self, deadline: float) -> None:
        """Write what is queued (the kernel delivers what it accepted after the close), at
        most until ``deadline`` (monotonic s)."""
        while self.client is not None and self.tx.data and time.monotonic() < deadline:
            self.write(b'')
            time.sleep(0.002)

    def close(self) -> None:
        self._drop_client()
        if self.server is not None:
            self.server.close()
            self.server = None
