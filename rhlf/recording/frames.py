"""Camera frames in a recording, optionally and at a low rate: JPEG images as ``foxglove.CompressedImage``.

Recordings hold no images by default (the fixes are what the team used). Asked for a rate (``rhlf camera run
--record-frames HZ``, ``rhlf demo --camera vision --record-frames HZ``), :class:`FrameTap` keeps at most that many
frames per second of each camera, on ``/camera/ID/image``, stamped with the image's capture time in team time.
The camera's thread only decides whether a frame is due and hands a copy of it over; the recording's writer
thread encodes the JPEG (OpenCV, the ``vision`` extra), so detection never waits for it.
"""
from __future__ import annotations

import base64
import threading

import numpy as np

from .schemas import stamp
from .writer import McapRecorder

#: JPEG quality of recorded frames (OpenCV's 0-100 scale): markers stay legible at about 100 kB per 1280 x 720.
JPEG_QUALITY = 80


def frame_topic(camera: str) -> str:
    """The channel of ``camera``'s frames."""
    return f"/camera/{camera}/image"


class FrameTap:
    """Frames of any number of cameras into ``recorder``, at most ``rate_hz`` per camera (see the module
    docstring). Thread-safe: each camera may offer from its own thread."""

    def __init__(self, recorder: McapRecorder, rate_hz: float, quality: int = JPEG_QUALITY) -> None:
        if not rate_hz > 0:
            raise ValueError(f"the recorded frame rate must be > 0 Hz, got {rate_hz!r}")
        if not 0 <= quality <= 100:
            raise ValueError(f"the JPEG quality must be 0..100, got {quality!r}")
        self._rec = recorder
        self.period_s = 1.0 / rate_hz
        self.quality = int(quality)
        self.frames = 0
        """Frames handed to the recording so far."""
        self._next: dict[str, float] = {}
        self._lock = threading.Lock()

    def _due(self, camera: str, t_s: float) -> bool:
        with self._lock:
            due = self._next.get(camera)
            if due is not None and t_s < due - 1e-9:
                return False
            nxt = t_s + self.period_s if due is None else due + self.period_s
            self._next[camera] = nxt if nxt > t_s + 1e-9 else t_s + self.period_s     # a gap skips, not bursts
            self.frames += 1
            return True

    def offer(self, camera: str, t_s: float, image: np.ndarray) -> bool:
        """Record this frame of ``camera`` (an 8-bit grey or BGR image captured at team time ``t_s``, s) if one is
        due; True if it was taken. Never waits for the encoding or the disk."""
        if not self._due(camera, t_s):
            return False
        self._rec.defer(self._message, camera, t_s, np.array(image, copy=True))
        return True

    def _message(self, camera: str, t_s: float, image: np.ndarray):
        import cv2
        ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise ValueError(f"camera {camera}: a {image.shape} frame could not be JPEG-encoded")
        yield "json", frame_topic(camera), "foxglove.CompressedImage", t_s, {
            "timestamp": stamp(t_s), "frame_id": f"camera/{camera}", "format": "jpeg",
            "data": base64.b64encode(jpeg.tobytes()).decode("ascii")}
