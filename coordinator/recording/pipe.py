"""The frames between the coordinator and its recording process (:mod:`.remote`, :mod:`.child`).

A frame is a MessagePack array behind its 4-byte little-endian length. Coordinator → recording
(the child's stdin):

===================================  ==========================================================
``["bulk", topic, key, enc, data]``  a telemetry or truth payload as it came off the bus
``["result", data]``                 a ``RunResult`` (validated, re-encoded by the bus)
``["replay", result, body]``         a stored run to draw again (its result and packed samples)
``["finish", results_json]``         draw the results view and close the recording
``["close"]``                        close the recording (a stopped campaign)
===================================  ==========================================================

Recording → coordinator (a pipe of its own): ``["ready", path, grpc_url, viewer_url]`` once the
sinks are open, ``["keep", run_id, body]`` for every completed run's packed samples (the store
keeps them), ``["done", runs_logged, dropped]`` when the recording is closed.
"""

from __future__ import annotations

import os
import struct

import msgspec

_LEN = struct.Struct("<I")
_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(list)


def frame(*fields: object) -> bytes:
    """One frame of ``fields``."""
    body = _encoder.encode(list(fields))
    return _LEN.pack(len(body)) + body


class FrameReader:
    """Frames from a file descriptor, in order; :meth:`next` is ``None`` at end of file."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._buf = bytearray()

    def _fill(self, n: int) -> bool:
        while len(self._buf) < n:
            chunk = os.read(self.fd, max(65536, n - len(self._buf)))
            if not chunk:
                return False
            self._buf += chunk
        return True

    def next(self) -> list | None:
        """The next frame's fields, or ``None`` once the writer has closed its end."""
        if not self._fill(_LEN.size):
            return None
        (size,) = _LEN.unpack_from(self._buf)
        if not self._fill(_LEN.size + size):
            return None
        body = bytes(self._buf[_LEN.size : _LEN.size + size])
        del self._buf[: _LEN.size + size]
        return _decoder.decode(body)
