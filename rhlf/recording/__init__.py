"""Recordings of runs: one MCAP file per process (:mod:`.tap`, :mod:`.writer`), read back (:mod:`.reader`) for
``aria-replay``, ``rhlf plot`` and ``rhlf export``, merged by ``rhlf collect`` (:mod:`.merge`), and served live
over the Foxglove WebSocket protocol by ``rhlf view`` (:mod:`.live`). See docs/recording.md.

Needs the ``record`` extra (``mcap``, ``mcap-ros2-support``; ``foxglove-sdk`` for the live view):
:func:`recording_available`, :data:`RECORD_HINT`.
"""
from __future__ import annotations

from .writer import RECORD_HINT, recording_available

__all__ = ["RECORD_HINT", "recording_available"]
