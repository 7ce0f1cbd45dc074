"""pyserial handler for ``emu://NAME``: a port connected to an in-process emulated robot.

Opened as any other port: ``serial.serial_for_url("emu://leader", timeout=0.1)``. The URL scheme is
registered with pyserial when :mod:`aria_link.emulator` is imported (the code creating the emulator
does that; the code opening the port need not). Settings (baud rate, parity, ...) are accepted and
have no effect, as on a pseudo-terminal. Reads honour ``timeout`` (None blocks until ``size`` bytes
arrived, 0 returns at once, > 0 waits at most that many wall-clock seconds). When the emulated port
is unplugged, or the robot is opened by another port, reads (once the bytes already received are
consumed) and writes raise ``serial.SerialException``, as a vanished USB adapter does; reopening
works again once it is plugged back in.
"""
from __future__ import annotations

import threading
import time

from serial.serialutil import PortNotOpenError, SerialBase, SerialException, to_bytes


class Serial(SerialBase):
    """A pyserial port on an emulated robot's in-process endpoint."""

    BAUDRATES = (50, 75, 110, 134, 150, 200, 300, 600, 1200, 1800, 2400, 4800,
                 9600, 19200, 38400, 57600, 115200, 230400)

    def __init__(self, *args, **kwargs) -> None:
        self._buf = bytearray()
        self._cond = threading.Condition()
        self._endpoint = None
        self._lost_reason: str | None = None
        self._cancel = False
        super().__init__(*args, **kwargs)

    # ---- called by the endpoint (robot side) ----
    def _deliver(self, data: bytes) -> None:
        with self._cond:
            self._buf += data
            self._cond.notify_all()

    def _lost(self, reason: str) -> None:
        with self._cond:
            self._lost_reason = reason
            self._cond.notify_all()

    # ---- pyserial API ----
    def open(self) -> None:
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self.is_open:
            raise SerialException("Port is already open.")
        from ..endpoints import lookup

        try:
            endpoint = lookup(self._port)
        except KeyError:
            raise SerialException(f"could not open port {self._port}: no emulated robot of that name "
                                  "in this process") from None
        with self._cond:
            self._buf.clear()
            self._lost_reason = None
        endpoint.connect(self)
        self._endpoint = endpoint
        self.is_open = True

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            ep, self._endpoint = self._endpoint, None
            if ep is not None:
                ep.disconnect(self)
            with self._cond:
                self._cond.notify_all()

    def _reconfigure_port(self, *args, **kwargs) -> None:
        """Settings have no effect on an emulated port."""

    def from_url(self, url: str) -> str:
        return url

    @property
    def in_waiting(self) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        with self._cond:
            return len(self._buf)

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise PortNotOpenError()
        timeout = self._timeout
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            self._cancel = False
            while len(self._buf) < size:
                if self._lost_reason is not None:
                    if self._buf:
                        break
                    raise SerialException(f"read failed: {self._lost_reason}")
                if not self.is_open or self._cancel:
                    break
                if deadline is None:
                    self._cond.wait(0.5)
                else:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._cond.wait(left)
            out = bytes(self._buf[:size])
            del self._buf[:size]
            return out

    def write(self, data) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        data = to_bytes(data)
        if self._lost_reason is not None or self._endpoint is None:
            raise SerialException(f"write failed: {self._lost_reason or 'port closed'}")
        self._endpoint.client_write(self, data)
        return len(data)

    def flush(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()

    def reset_input_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        with self._cond:
            self._buf.clear()

    def reset_output_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()

    def cancel_read(self) -> None:
        with self._cond:
            self._cancel = True
            self._cond.notify_all()

    @property
    def out_waiting(self) -> int:
        return 0

    def _update_break_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True
