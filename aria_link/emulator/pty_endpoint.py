"""A pseudo-terminal endpoint: the robot appears as a serial device, ``/dev/pts/N``.

The emulator keeps the master side and also holds the slave side open itself (in raw mode), so a
client may open, close and reopen the device any number of times without the master seeing a
hang-up; bytes written while no client has it open wait in the terminal's input queue, and
pyserial's ``open()`` discards them. Baud rate and other settings a client makes are harmless.
Unplugging closes both sides (the client's next read fails, the device node goes away); plugging
back in opens a new pair, which usually has another number: give ``link`` (a path) to keep a stable
name, a symlink that always points at the current device.
"""
from __future__ import annotations

import errno
import os
import termios
import tty
from typing import Optional

from .endpoints import Endpoint


_SPEEDS = {getattr(termios, f"B{b}"): b for b in (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400)
           if hasattr(termios, f"B{b}")}


class PtyEndpoint(Endpoint):
    """A pty pair; ``url`` is the device path (or the symlink ``link`` when given)."""

    kind = "pty"

    def __init__(self, link: Optional[str] = None) -> None:
        super().__init__()
        self.link = link
        self.master = -1
        self._slave = -1
        self.device: Optional[str] = None
        self.bytes_lost = 0

    @property
    def url(self) -> str:
        return self.link or self.device or ""

    def start(self) -> None:
        self._open()

    def _open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master, self._slave = master, slave
        self.device = os.ttyname(slave)
        if self.link:
            tmp = f"{self.link}.tmp{os.getpid()}"
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            os.symlink(self.device, tmp)
            os.replace(tmp, self.link)
        if self.loop is not None:
            self.loop.register(self.master, self._readable)

    def _shut(self) -> None:
        if self.master >= 0:
            if self.loop is not None:
                self.loop.unregister(self.master)
            for fd in (self.master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self._slave = -1

    def client_baud(self) -> Optional[int]:
        """The line's output speed as the client set it (baud), read through the emulator's own slave fd."""
        if self._slave < 0:
            return None
        try:
            speed = termios.tcgetattr(self._slave)[5]
        except termios.error:
            return None
        return _SPEEDS.get(speed)

    def _readable(self) -> None:
        if self.master < 0:
            return
        try:
            data = os.read(self.master, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:  # no slave open (cannot happen while we hold it); just retry later
                return
            raise
        self._from_client(data)

    def write(self, data: bytes) -> bool:
        if self.master < 0:
            return False
        try:
            n = os.write(self.master, data)
        except (BlockingIOError, OSError):
            self.bytes_lost += len(data)
            return False
        if n < len(data):
            self.bytes_lost += len(data) - n
        return True

    def unplug(self) -> None:
        self._shut()
        if self.link:
            try:
                os.unlink(self.link)
            except FileNotFoundError:
                pass

    def replug(self) -> None:
        if self.master < 0 and not self.closed:
            self._open()

    def close(self) -> None:
        if self.closed:
            return
        self.unplug()
        super().close()
