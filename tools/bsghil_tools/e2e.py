"""E2E protection of the bench DBC, written independently of the Rust implementation.

AUTOSAR E2E profile 1 style: a 4-bit alive counter and a CRC-8 SAE J1850 (polynomial 0x1D,
initial value 0xFF, final XOR 0xFF) over the message's data ID (low byte, then high byte) and
the payload without the CRC byte. Messages declare it with the DBC attributes ``E2EDataID``
(message) and ``E2ESignalType`` (signal: ``Counter`` or ``CRC``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cantools


def crc8_sae_j1850(data: bytes, crc: int = 0xFF, final_xor: int = 0xFF) -> int:
    """Bitwise CRC-8 SAE J1850 (no table: a second, independent formulation)."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ final_xor


@dataclass(frozen=True)
class E2eSpec:
    """Where a message keeps its E2E fields."""

    data_id: int
    counter_signal: str
    crc_signal: str
    crc_byte: int


def _attr(obj, name):
    attrs = getattr(obj.dbc, "attributes", None) if obj.dbc is not None else None
    if not attrs or name not in attrs:
        return None
    return attrs[name].value


def _enum_label(db_dbc, name, value):
    """Enum attribute values come as an index into the definition's choices."""
    if isinstance(value, str):
        return value
    try:
        return db_dbc.attribute_definitions[name].choices[int(value)]
    except (AttributeError, KeyError, IndexError, TypeError, ValueError):
        return None


def e2e_spec(msg: cantools.database.can.Message, db: cantools.database.can.Database) -> E2eSpec | None:
    """The E2E fields of a cantools message, from its attributes (None if unprotected)."""
    data_id = _attr(msg, "E2EDataID")
    if data_id is None:
        return None
    counter = crc = None
    for sig in msg.signals:
        role = _enum_label(db.dbc, "E2ESignalType", _attr(sig, "E2ESignalType"))
        if role == "Counter":
            counter = sig
        elif role == "CRC":
            crc = sig
    if counter is None or crc is None:
        return None
    return E2eSpec(int(data_id), counter.name, crc.name, crc.start // 8)


def frame_crc(spec: E2eSpec, payload: bytes) -> int:
    """CRC over data ID (little endian) and the payload without the CRC byte."""
    covered = bytes([spec.data_id & 0xFF, spec.data_id >> 8]) + payload[: spec.crc_byte] + payload[spec.crc_byte + 1 :]
    return crc8_sae_j1850(covered)


def protect(db, msg: cantools.database.can.Message, values: dict, counter: int) -> bytes:
    """Encodes ``values`` with the counter set and the CRC filled in."""
    spec = e2e_spec(msg, db)
    values = dict(values)
    if spec is None:
        return msg.encode(values)
    values[spec.counter_signal] = counter & 0x0F
    values[spec.crc_signal] = 0
    data = bytearray(msg.encode(values, scaling=True, strict=True))
    data[spec.crc_byte] = frame_crc(spec, bytes(data))
    return bytes(data)


def check(db, msg: cantools.database.can.Message, payload: bytes) -> bool:
    """True when the payload's CRC matches (or the message is unprotected)."""
    spec = e2e_spec(msg, db)
    return spec is None or frame_crc(spec, payload) == payload[spec.crc_byte]
