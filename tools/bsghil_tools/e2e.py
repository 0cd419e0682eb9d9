"""E2E protection, written independently of the Rust implementation (bitwise CRCs, no tables).

The bench DBC's: a 4-bit alive counter and a CRC-8 SAE J1850 (polynomial 0x1D, initial value
0xFF, final XOR 0xFF) over the message's data ID (low byte, then high byte) and the payload
without the CRC byte, declared with the DBC attributes ``E2EDataID`` (message) and
``E2ESignalType`` (signal: ``Counter`` or ``CRC``). A bsg-hil scenario's ``[bus.e2e]`` schemes
(:func:`spec_from_config`, :func:`scheme_checksum`) for every other DBC.
"""

from __future__ import annotations

from dataclasses import dataclass

import cantools


def crc8_sae_j1850(data: bytes, crc: int = 0xFF, final_xor: int = 0xFF) -> int:
    """Bitwise CRC-8 SAE J1850 (no table: a second, independent formulation)."""
    return crc8(data, 0x1D, crc, final_xor)


@dataclass(frozen=True)
class E2eSpec:
    """Where a message keeps its E2E fields, and its scheme (the DBC attributes' default, or a
    ``[bus.e2e.<Message>]`` table of a bsg-hil scenario: :func:`spec_from_config`)."""

    data_id: int
    counter_signal: str | None
    crc_signal: str | None
    crc_byte: int | None
    scheme: str = "crc8-sae-j1850"
    # The counter's bit positions (bit k of byte b is 8 b + k), least significant first.
    counter_bits: tuple = ()
    data_id_mode: str = "both"
    data_id_list: tuple = ()
    init: int = 0
    covered: tuple | None = None
    # scheme crc8 (reveng's parameters of a CRC-8; the data ID's bytes and where they go)
    poly: int = 0
    xor_out: int = 0
    reflect: bool = False
    data_id_bytes: str = "none"
    data_id_at: str = "start"
    negate: bool = False
    # The checksum signal's bit positions (least significant first; empty: its one byte at
    # crc_byte) and the scheme's CRC width (crc16, crc32, autosar-p5).
    crc_bits: tuple = ()
    width: int = 8
    # Profile 1's nibble mode: the first bit of the data ID's nibble in the frame (else None).
    nibble_bit: int | None = None

    @property
    def modulus(self) -> int:
        """Counter values in use: 0..14 for profile 1, else every value of its bits."""
        return 15 if self.scheme == "autosar-p1" else 1 << len(self.counter_bits)


def signal_bits(sig) -> list:
    """A cantools signal's bit positions (bit k of byte b is 8 b + k), least significant first:
    Intel upwards from the start bit, Motorola from its most significant bit (the DBC start bit)
    down each byte and on into the next."""
    if sig.byte_order == "little_endian":
        return list(range(sig.start, sig.start + sig.length))
    bits, p = [], sig.start
    for _ in range(sig.length):
        bits.append(p)
        p = p - 1 if p % 8 else p + 15
    return bits[::-1]


def get_bits(data, bits) -> int:
    """The unsigned value at ``bits`` (least significant first) of a payload."""
    return sum(((data[b // 8] >> (b % 8)) & 1) << i for i, b in enumerate(bits))


def set_bits(data: bytearray, bits, value: int) -> bytearray:
    """Writes ``value`` into ``bits`` (least significant first) of a payload, in place."""
    for i, b in enumerate(bits):
        if (value >> i) & 1:
            data[b // 8] |= 1 << (b % 8)
        else:
            data[b // 8] &= ~(1 << (b % 8)) & 0xFF
    return data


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
    return E2eSpec(int(data_id), counter.name, crc.name, crc.start // 8, counter_bits=tuple(signal_bits(counter)))


SCHEMES = ("none", "counter", "xor", "crc8-sae-j1850", "crc8-autosar", "autosar-p1", "autosar-p2", "crc8", "sum",
           "crc16", "crc32", "autosar-p5")
# The width of each scheme's checksum signal (8 bits for the others).
CHECKSUM_BITS = {"crc16": 16, "crc32": 32, "autosar-p5": 16}
CRC_MODELS = ("crc8", "crc16", "crc32")
# The keys of the parametrised schemes, and which take each.
MODEL_KEYS = {"poly": CRC_MODELS, "reflect": CRC_MODELS, "data_id_at": CRC_MODELS, "xor_out": CRC_MODELS + ("sum",),
              "data_id_bytes": CRC_MODELS + ("sum",), "negate": ("sum",)}
CONFIG_KEYS = {"scheme", "counter", "checksum", "data_id", "data_id_mode", "data_id_list", "data_id_nibble_bit",
               "init", "bytes", "max_delta"} | set(MODEL_KEYS)


class ConfigError(ValueError):
    pass


def spec_from_config(msg: cantools.database.can.Message, table: dict, where: str) -> E2eSpec | None:
    """A message's E2E from its ``[bus.e2e.<Message>]`` table (as ``bsg-hil config`` prints it,
    checked there against the DBC already; checked again here for what this module reads).
    None for scheme ``none``. ``where`` names the file and table in errors."""
    unknown = set(table) - CONFIG_KEYS
    if unknown:
        raise ConfigError(f"{where}: key {sorted(unknown)[0]!r}: unknown (known: {', '.join(sorted(CONFIG_KEYS))})")
    scheme = table.get("scheme")
    if scheme not in SCHEMES:
        raise ConfigError(f"{where}: key 'scheme': {scheme!r} is not one of {', '.join(SCHEMES)}")
    if scheme == "none":
        return None

    def signal(key):
        name = table.get(key)
        if name is None:
            return None
        name = name.rsplit(".", 1)[-1]  # `Message.Signal` or `Signal`, as bsg-hil takes it
        try:
            return msg.get_signal_by_name(name)
        except KeyError:
            raise ConfigError(f"{where}: key {key!r}: {msg.name} has no signal {name!r}") from None

    counter, crc = signal("counter"), signal("checksum")
    if scheme in ("counter", "autosar-p1", "autosar-p2", "autosar-p5") and counter is None:
        raise ConfigError(f"{where}: key 'counter': scheme {scheme} needs one")
    if scheme != "counter" and crc is None:
        raise ConfigError(f"{where}: key 'checksum': scheme {scheme} needs one")
    width = CHECKSUM_BITS.get(scheme, 8)
    if crc is not None and (crc.length != width or crc.start % 8 != (0 if crc.byte_order == "little_endian" else 7)):
        raise ConfigError(f"{where}: key 'checksum': {crc.name} is not a byte-aligned {width}-bit signal")
    if scheme == "autosar-p5" and crc.byte_order != "little_endian":
        raise ConfigError(f"{where}: key 'checksum': profile 5's CRC is sent low byte first (Intel); "
                          f"{crc.name} is Motorola")
    for key in sorted(set(MODEL_KEYS) & set(table)):
        if scheme not in MODEL_KEYS[key]:
            raise ConfigError(f"{where}: key {key!r}: only scheme {', '.join(MODEL_KEYS[key])} takes it")
    if scheme in CRC_MODELS and "poly" not in table:
        raise ConfigError(f"{where}: key 'poly': scheme {scheme} needs its polynomial")
    nibble = scheme == "autosar-p1" and table.get("data_id_mode") == "nibble"
    if "data_id_nibble_bit" in table and not nibble:
        raise ConfigError(f"{where}: key 'data_id_nibble_bit': only autosar-p1 with data_id_mode = \"nibble\" takes it")
    covered = table.get("bytes")
    return E2eSpec(
        data_id=int(table.get("data_id", 0)),
        counter_signal=counter.name if counter is not None else None,
        crc_signal=crc.name if crc is not None else None,
        crc_byte=crc.start // 8 if crc is not None else None,
        scheme=scheme,
        counter_bits=tuple(signal_bits(counter)) if counter is not None else (),
        data_id_mode=table.get("data_id_mode", "both"),
        data_id_list=tuple(table.get("data_id_list", ())),
        init=int(table.get("init", 0)),
        covered=tuple(covered) if covered is not None else None,
        poly=int(table.get("poly", 0)),
        xor_out=int(table.get("xor_out", 0)),
        reflect=bool(table.get("reflect", False)),
        data_id_bytes=table.get("data_id_bytes", "low-high" if "data_id" in table else "none"),
        data_id_at=table.get("data_id_at", "start"),
        negate=bool(table.get("negate", False)),
        crc_bits=tuple(signal_bits(crc)) if crc is not None else (),
        width=width,
        nibble_bit=int(table.get("data_id_nibble_bit", 12)) if nibble else None,
    )


def frame_crc(spec: E2eSpec, payload: bytes) -> int:
    """The checksum ``payload`` must carry under ``spec``'s scheme (CRC-8 SAE J1850 over the
    data ID, low byte first, and the payload without the checksum byte, by default)."""
    counter = get_bits(payload, spec.counter_bits) if spec.counter_bits else 0
    return scheme_checksum(spec.scheme, bytes(payload), spec.crc_byte, counter=counter, data_id=spec.data_id,
                           data_id_mode=spec.data_id_mode, data_id_list=list(spec.data_id_list), init=spec.init,
                           covered=spec.covered, poly=spec.poly, xor_out=spec.xor_out, reflect=spec.reflect,
                           data_id_bytes=spec.data_id_bytes, data_id_at=spec.data_id_at, negate=spec.negate,
                           crc_len=spec.width // 8)


def read_crc(spec: E2eSpec, payload) -> int:
    """The checksum a frame carries (its checksum signal, in its byte order)."""
    return get_bits(payload, spec.crc_bits) if spec.crc_bits else payload[spec.crc_byte]


def write_crc(spec: E2eSpec, data: bytearray) -> bytearray:
    """Fills in the checksum ``spec``'s scheme asks of ``data`` (in place), after the data ID's
    nibble in profile 1's nibble mode (the CRC covers it)."""
    if spec.nibble_bit is not None:
        set_bits(data, range(spec.nibble_bit, spec.nibble_bit + 4), (spec.data_id >> 8) & 0x0F)
    c = frame_crc(spec, bytes(data))
    if spec.crc_bits:
        return set_bits(data, spec.crc_bits, c)
    data[spec.crc_byte] = c
    return data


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


# --- The E2E schemes of bsg-hil's [bus.e2e], written independently (bitwise CRCs, no tables) ---


def crc8(data: bytes, poly: int, init: int, xorout: int) -> int:
    """A bitwise CRC-8 (MSB first): CRC-8 SAE J1850 is (0x1D, 0xFF, 0xFF), CRC-8/AUTOSAR (0x2F,
    0xFF, 0xFF)."""
    return crc_bitwise(data, 8, poly, init, xorout, False)


def crc8_reflected(data: bytes, poly: int, init: int, xorout: int) -> int:
    """A bitwise reflected CRC-8 (refin = refout = true): :func:`crc_bitwise` reflected."""
    return crc_bitwise(data, 8, poly, init, xorout, True)


def crc_bitwise(data: bytes, width: int, poly: int, init: int, xorout: int, reflect: bool) -> int:
    """A bitwise CRC of any width of the Rocksoft model (no tables: a formulation independent of
    the Rust one). Reflected, it runs LSB first with the reversed polynomial: the register holds
    the model's register reflected, so it starts at the reflected ``init`` and needs no
    reflection at the end."""
    mask = (1 << width) - 1
    rev = lambda x: int(f"{x:0{width}b}"[::-1], 2)
    if reflect:
        rpoly, crc = rev(poly), rev(init)
        for b in data:
            crc ^= b
            for _ in range(8):
                crc = (crc >> 1) ^ rpoly if crc & 1 else crc >> 1
        return crc ^ xorout
    crc = init
    for b in data:
        crc ^= b << (width - 8)
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & mask if crc >> (width - 1) & 1 else (crc << 1) & mask
    return crc ^ xorout


def scheme_checksum(scheme: str, frame: bytes, crc_byte: int, counter: int = 0, data_id: int = 0,
                    data_id_mode: str = "both", data_id_list=None, init: int = 0, covered=None, poly: int = 0,
                    xor_out: int = 0, reflect: bool = False, data_id_bytes: str = "none",
                    data_id_at: str = "start", negate: bool = False, crc_len: int = 1) -> int:
    """The checksum a frame must carry under a scheme (see src/dbc/e2e.rs for the table); the
    checksum's ``crc_len`` bytes from ``crc_byte`` on are left out of the covered bytes."""
    lo, hi = covered if covered else (0, len(frame))
    data = bytes(b for i, b in enumerate(frame) if lo <= i < hi and not crc_byte <= i < crc_byte + crc_len)
    ident = bytes([data_id & 0xFF, data_id >> 8])
    if scheme == "xor":
        x = init
        for b in data:
            x ^= b
        return x
    if scheme == "crc8-sae-j1850":
        return crc8(ident + data, 0x1D, 0xFF, 0xFF)
    if scheme == "crc8-autosar":
        return crc8(ident + data, 0x2F, 0xFF, 0xFF)
    if scheme == "autosar-p1":
        head = {"both": ident, "low": ident[:1], "alt": ident[:1] if counter % 2 == 0 else ident[1:],
                "nibble": bytes([ident[0], 0])}[data_id_mode]
        return crc8(head + data, 0x1D, 0x00, 0x00)
    if scheme == "autosar-p2":
        return crc8(data + bytes([data_id_list[counter & 0x0F]]), 0x2F, 0xFF, 0xFF)
    idb = {"none": b"", "low-high": ident, "high-low": ident[::-1], "low": ident[:1]}[data_id_bytes]
    if scheme == "sum":
        total = (init + sum(idb) + sum(data)) % 256
        return ((-total) % 256 if negate else total) ^ xor_out
    if scheme == "crc8":
        fed = idb + data if data_id_at == "start" else data + idb
        return (crc8_reflected if reflect else crc8)(fed, poly, init, xor_out)
    if scheme in ("crc16", "crc32"):
        fed = idb + data if data_id_at == "start" else data + idb
        return crc_bitwise(fed, 16 if scheme == "crc16" else 32, poly, init, xor_out, reflect)
    if scheme == "autosar-p5":
        # CRC-16/CCITT-FALSE over the data, then the data ID, low byte first.
        return crc_bitwise(data + ident, 16, 0x1021, 0xFFFF, 0x0000, False)
    raise ValueError(scheme)
