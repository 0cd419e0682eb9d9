"""The E2E schemes of [bus.e2e] against an independent Python implementation (bitwise CRCs,
tools/bsghil_tools/e2e.py): `bsg-hil dbc encode --config` fills counter and checksum for random
payloads of every scheme (tests/dbc/e2e_schemes.toml), cantools places the signals, Python
recomputes the checksum; and `bsg-hil dbc decode` accepts exactly the frames whose checksum is
right."""

import json
import random
import subprocess

import cantools
import pytest

from bsghil_tools import e2e

CFG = "tests/dbc/e2e_schemes.toml"
SCHEMES = {
    "X_Xor": dict(scheme="xor", init=0xA5, chk="Chks"),
    "J_Crc": dict(scheme="crc8-sae-j1850", data_id=0x1234, chk="Crc"),
    "A_Crc": dict(scheme="crc8-autosar", data_id=0xBEEF, chk="Crc"),
    "P1": dict(scheme="autosar-p1", data_id=0x123, data_id_mode="alt", chk="Crc"),
    "P2": dict(scheme="autosar-p2", data_id_list=[0x86, 0x12, 0x34, 0x56, 0x78, 0x9A, 0xBC, 0xDE, 0xF0, 0x0F, 0x1E,
                                                  0x2D, 0x3C, 0x4B, 0x5A, 0x69], chk="Crc"),
    "M_Moto": dict(scheme="xor", covered=(1, 8), chk="Chks"),
}


@pytest.mark.parametrize("name", list(SCHEMES))
def test_encoded_checksums_match_an_independent_implementation(bsg_hil, root, name):
    db = cantools.database.load_file(root / "tests/dbc/e2e_schemes.dbc")
    msg = db.get_message_by_name(name)
    spec = dict(SCHEMES[name])
    chk = spec.pop("chk")
    crc_byte = msg.get_signal_by_name(chk).start // 8
    rng = random.Random(name)
    for _ in range(25):
        counter = rng.randrange(15 if spec["scheme"] == "autosar-p1" else 16)
        a, b = rng.randint(-3000, 3000), rng.randint(0, 60000)
        p = subprocess.run([str(bsg_hil), "dbc", "encode", "--config", CFG, name, f"A={a}", f"B={b}", f"Cnt={counter}"],
                           cwd=root, capture_output=True, text=True, check=True)
        ident, data = p.stdout.strip().split("#")
        frame = bytes.fromhex(data)
        assert int(ident, 16) == msg.frame_id
        v = msg.decode(frame, decode_choices=False, scaling=False)
        assert v["Cnt"] == counter and v["B"] == b
        want = e2e.scheme_checksum(spec["scheme"], frame, crc_byte, counter=counter, **{k: w for k, w in spec.items() if k != "scheme"})
        assert frame[crc_byte] == want, (name, frame.hex(), hex(want))
        # decode: the right checksum is accepted, one flipped data bit is not.
        bad = bytearray(frame)
        bad[(crc_byte + 3) % 8] ^= 0x04
        out = subprocess.run([str(bsg_hil), "dbc", "decode", "--config", CFG, f"{ident}#{frame.hex()}",
                              f"{ident}#{bytes(bad).hex()}"], cwd=root, capture_output=True, text=True, check=True)
        good_j, bad_j = [json.loads(l) for l in out.stdout.splitlines()]
        assert good_j["e2e_crc_ok"] is True and bad_j["e2e_crc_ok"] is False


@pytest.mark.parametrize("dbc", ["dbc/bsg_p0.dbc", "dbc/examples/acme_bsg48_mcu.dbc", "tests/dbc/e2e_schemes.dbc",
                                 "tests/dbc/foreign_j1939.dbc"])
def test_signal_bits_place_values_where_cantools_does(root, dbc):
    """The gateway writes a vendor's counter by bit positions (Intel or Motorola): each integer
    signal's value set with ``set_bits`` into a random payload decodes to that value in cantools,
    and no other signal's bits change."""
    db = cantools.database.load_file(root / dbc)
    rng = random.Random(dbc)
    n = 0
    for msg in db.messages:
        if msg.is_multiplexed() or msg.length > 8:
            continue
        for sig in msg.signals:
            if sig.is_float:
                continue
            for _ in range(8):
                data = bytearray(rng.randrange(256) for _ in range(msg.length))
                before = msg.decode(bytes(data), decode_choices=False, scaling=False)
                v = rng.randrange(1 << sig.length)
                e2e.set_bits(data, e2e.signal_bits(sig), v)
                after = msg.decode(bytes(data), decode_choices=False, scaling=False)
                assert after[sig.name] & ((1 << sig.length) - 1) == v, (msg.name, sig.name)
                assert e2e.get_bits(data, e2e.signal_bits(sig)) == v
                for other in msg.signals:
                    if other.name != sig.name and not set(e2e.signal_bits(other)) & set(e2e.signal_bits(sig)):
                        assert after[other.name] == before[other.name], (msg.name, sig.name, other.name)
                n += 1
    assert n > 100
