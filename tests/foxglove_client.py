"""A Foxglove WebSocket client for the tests of ``rhlf view``: subscribes to every channel the server advertises and
keeps, per topic, the count of messages received, the latest (decoded) and, for the topics asked for, all."""
from __future__ import annotations

import json
import struct
import threading
import time
from typing import Callable, Iterable

from websockets.sync.client import connect


class FoxgloveClient:
    """Connected on construction; use as a context manager (or call :meth:`close`)."""

    def __init__(self, url: str, keep: Iterable[str] = ()) -> None:
        self._conn = connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=10,
                             max_size=None)
        self.ws = self._conn.__enter__()       # the connection's own context: closed by close()
        self.keep = frozenset(keep)
        self.subs: dict[int, str] = {}
        self.received: dict[str, int] = {}
        self.schemas: dict[str, str] = {}
        self.last: dict[str, dict] = {}
        """Each topic's latest message (decoded)."""
        self.messages: dict[str, list[dict]] = {}
        """Every message (decoded) of the topics in ``keep``."""
        self.decoded_ok = True
        self._cond = threading.Condition()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._main, daemon=True)
        self.thread.start()

    def _main(self) -> None:
        while not self.stop.is_set():
            try:
                data = self.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - the server went away
                return
            if isinstance(data, str):
                self._advertised(json.loads(data))
            elif data and data[0] == 1:
                self._message(data)

    def _advertised(self, msg: dict) -> None:
        if msg.get("op") != "advertise":
            return
        subs = []
        for ch in msg["channels"]:
            self.schemas[ch["topic"]] = ch.get("schemaName", "")
            sid = len(self.subs) + 1
            self.subs[sid] = ch["topic"]
            subs.append({"id": sid, "channelId": ch["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def _message(self, data: bytes) -> None:
        sid, _t = struct.unpack_from("<IQ", data, 1)
        topic = self.subs.get(sid, "?")
        try:
            message = json.loads(data[13:])
        except ValueError:
            self.decoded_ok = False
            return
        with self._cond:
            self.last[topic] = message
            if topic in self.keep:
                self.messages.setdefault(topic, []).append(message)
            self.received[topic] = self.received.get(topic, 0) + 1
            self._cond.notify_all()
        self.on_message(topic, message)

    def on_message(self, topic: str, message: dict) -> None:
        """Called (in the client's thread) for every message received; nothing by default."""

    def wait_for(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        """Wait until ``condition()`` (checked at each message) holds, at most ``timeout_s`` s of wall time."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not condition():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self._conn.__exit__(None, None, None)

    def __enter__(self) -> "FoxgloveClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
