"""Golden vectors of the serial protocol: messages and their exact frame bytes.

``serial_vectors.json`` (beside this module) is the reference both codecs are tested against:
the Python codec in ``tests/schemas/test_serial_protocol.py`` and the firmware's C++ codec in its
host
tests. Its shape::

    {"protocol_version": 1,
     "crc": "CRC-16/CCITT-FALSE",
     "valid":   [{"name": ..., "type": "Telemetry", "code": 20,
                  "fields": {"seq": 7, ...}, "frame": "<hex, delimiter included>"}, ...],
     "invalid": [{"name": ..., "frame": "<hex>", "reject": "bad_crc" | "bad_cobs" | ...}, ...]}

The valid vectors' ``name``, ``type`` and ``fields`` are the data: representative messages of
every type, with the extremes of every integer width, both signs and the longest strings. Their
``code`` and ``frame``, and the invalid frames (built by :func:`invalid_frames`), are what the
codec produces; ``python -m odocal.schemas.serial_vectors --write`` recomputes them. A codec
change that alters any byte fails the tests until the vectors are deliberately regenerated (a
protocol change, which bumps :data:`~odocal.schemas.serial_protocol.PROTOCOL_VERSION`).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import msgspec
from cobs import cobs

from odocal.schemas import serial_protocol as sp

VECTORS_PATH = Path(__file__).with_name("serial_vectors.json")


def golden_messages(path: Path = VECTORS_PATH) -> list[tuple[str, sp.Message]]:
    """The valid vectors' messages, by name: every type, extremes of every integer width, signs,
    strings."""
    return [(v["name"], getattr(sp, v["type"])(**v["fields"])) for v in load_vectors(path)["valid"]]


def invalid_frames() -> list[tuple[str, bytes, str]]:
    """Frames every decoder must drop: ``(name, frame, the DecoderStats counter it bumps)``."""
    good = sp.encode(sp.Accept(seq=3, ref_seq=4, run_id=1))
    flipped = bytearray(good)
    flipped[3] ^= 0x01
    payload = bytes([0x92, 0x63, 0x01])  # [99, 1]: a type nobody knows, correct CRC
    unknown = cobs.encode(payload + sp.crc16(payload).to_bytes(2, "big")) + b"\x00"
    bad_fields = bytes([0x92, 0x12, 0x01])  # Accept without its fields
    short = cobs.encode(bad_fields + sp.crc16(bad_fields).to_bytes(2, "big")) + b"\x00"
    return [
        ("bit_flip", bytes(flipped), "bad_crc"),
        ("cut_short", good[:3] + b"\x00", "bad_cobs"),
        ("too_short", cobs.encode(b"\x91\x05") + b"\x00", "truncated"),
        ("bad_cobs", bytes([0x09, 0x01, 0x02, 0x00]), "bad_cobs"),
        ("unknown_type", unknown, "unknown_type"),
        ("missing_fields", short, "bad_payload"),
        ("oversize", bytes([0xFF]) * 70 + b"\x00", "oversize"),
    ]


def build_vectors(path: Path = VECTORS_PATH) -> dict:
    """The vectors file's content: its messages, with codes and frames computed by the codec."""
    valid = []
    for name, msg in golden_messages(path):
        valid.append(
            {
                "name": name,
                "type": type(msg).__name__,
                "code": type(msg).__struct_config__.tag,
                "fields": {f: msgspec.to_builtins(getattr(msg, f)) for f in msg.__struct_fields__},
                "frame": sp.encode(msg).hex(),
            }
        )
    invalid = [{"name": n, "frame": f.hex(), "reject": r} for n, f, r in invalid_frames()]
    return {
        "protocol_version": sp.PROTOCOL_VERSION,
        "crc": "CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, big-endian)",
        "valid": valid,
        "invalid": invalid,
    }


def load_vectors(path: Path = VECTORS_PATH) -> dict:
    """The committed vectors."""
    return json.loads(path.read_text())


def main(argv: list[str] | None = None) -> int:
    """``--write``: recompute the vectors file's frames from its messages."""
    args = sys.argv[1:] if argv is None else argv
    if args != ["--write"]:
        print("usage: python -m odocal.schemas.serial_vectors --write", file=sys.stderr)
        return 2
    VECTORS_PATH.write_text(json.dumps(build_vectors(), indent=1) + "\n")
    print(f"wrote {VECTORS_PATH}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
