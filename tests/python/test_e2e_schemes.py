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
    "P1N": dict(scheme="autosar-p1", data_id=0x0A5C, data_id_mode="nibble", chk="Crc"),
    "P2": dict(scheme="autosar-p2", data_id_list=[0x86, 0x12, 0x34, 0x56, 0x78, 0x9A, 0xBC, 0xDE, 0xF0, 0x0F, 0x1E,
                                                  0x2D, 0x3C, 0x4B, 0x5A, 0x69], chk="Crc"),
    "M_Moto": dict(scheme="xor", covered=(1, 8), chk="Chks"),
    "C8": dict(scheme="crc8", poly=0x07, xor_out=0x55, data_id=0x4C21, data_id_bytes="high-low", chk="Crc"),
    "C8R": dict(scheme="crc8", poly=0x07, init=0xC1, reflect=True, data_id=0x0BAD, data_id_bytes="low-high",
                data_id_at="end", chk="Crc"),
    "S8": dict(scheme="sum", init=8, negate=True, data_id=0x1234, data_id_bytes="low-high", chk="Chks"),
    "P5": dict(scheme="autosar-p5", data_id=0x1234, chk="Crc"),
    "C16": dict(scheme="crc16", poly=0x8005, reflect=True, data_id=0x4C21, data_id_bytes="high-low", chk="Crc"),
    "C32": dict(scheme="crc32", poly=0xF4ACFB13, init=0xFFFFFFFF, xor_out=0xFFFFFFFF, reflect=True, data_id=0x0BAD,
                data_id_bytes="low-high", data_id_at="end", chk="Crc"),
    "W16": dict(scheme="crc16", poly=0x1021, init=0xFFFF, xor_out=0xFFFF, reflect=True, data_id=0x5A5A,
                data_id_bytes="low-high", data_id_at="end", chk="Crc"),
}


@pytest.mark.parametrize("name, width, poly, init, xorout, reflect", [
    ("Crc16CcittFalse", 16, 0x1021, 0xFFFF, 0, False), ("Crc16Arc", 16, 0x8005, 0, 0, True),
    ("Crc16X25", 16, 0x1021, 0xFFFF, 0xFFFF, True), ("Crc16Dnp", 16, 0x3D65, 0, 0xFFFF, True),
    ("Crc32", 32, 0x04C11DB7, 0xFFFFFFFF, 0xFFFFFFFF, True), ("Crc32Bzip2", 32, 0x04C11DB7, 0xFFFFFFFF, 0xFFFFFFFF, False),
    ("Crc32Autosar", 32, 0xF4ACFB13, 0xFFFFFFFF, 0xFFFFFFFF, True), ("Crc32Posix", 32, 0x04C11DB7, 0, 0xFFFFFFFF, False),
])
def test_the_independent_wide_crcs_agree_with_crccheck(name, width, poly, init, xorout, reflect):
    """The bitwise CRC-16s and CRC-32s against crccheck's catalogue classes (a third
    implementation), on the check string and random data."""
    from crccheck import crc
    ref = getattr(crc, name)
    rng = random.Random(name)
    for data in [b"123456789"] + [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12))) for _ in range(50)]:
        assert e2e.crc_bitwise(data, width, poly, init, xorout, reflect) == ref.calc(data), (name, data.hex())


@pytest.mark.parametrize("name, poly, init, xorout, reflect, check", [
    # The reveng catalogue's check values over "123456789".
    ("SMBUS", 0x07, 0x00, 0x00, False, 0xF4), ("I-432-1", 0x07, 0x00, 0x55, False, 0xA1),
    ("MIFARE-MAD", 0x1D, 0xC7, 0x00, False, 0x99), ("ROHC", 0x07, 0xFF, 0x00, True, 0xD0),
    ("MAXIM-DOW", 0x31, 0x00, 0x00, True, 0xA1), ("TECH-3250", 0x1D, 0xFF, 0x00, True, 0x97),
    ("BLUETOOTH", 0xA7, 0x00, 0x00, True, 0x26),
])
def test_the_independent_crc8s_give_the_catalogue_check_values(name, poly, init, xorout, reflect, check):
    assert (e2e.crc8_reflected if reflect else e2e.crc8)(b"123456789", poly, init, xorout) == check, name


@pytest.mark.parametrize("name", list(SCHEMES))
def test_encoded_checksums_match_an_independent_implementation(bsg_hil, root, name):
    db = cantools.database.load_file(root / "tests/dbc/e2e_schemes.dbc")
    msg = db.get_message_by_name(name)
    spec = dict(SCHEMES[name])
    chk = spec.pop("chk")
    crc_sig = msg.get_signal_by_name(chk)
    crc_byte, crc_bits = crc_sig.start // 8, e2e.signal_bits(crc_sig)
    if crc_sig.byte_order == "big_endian":
        crc_byte = min(crc_bits) // 8
    b_max = (1 << msg.get_signal_by_name("B").length) - 1
    rng = random.Random(name)
    for _ in range(25):
        counter = rng.randrange({"autosar-p1": 15, "autosar-p5": 256}.get(spec["scheme"], 16))
        a, b = rng.randint(-3000, 3000), rng.randint(0, min(b_max, 60000))
        p = subprocess.run([str(bsg_hil), "dbc", "encode", "--config", CFG, name, f"A={a}", f"B={b}", f"Cnt={counter}"],
                           cwd=root, capture_output=True, text=True, check=True)
        ident, data = p.stdout.strip().split("#")
        frame = bytes.fromhex(data)
        assert int(ident, 16) == msg.frame_id
        v = msg.decode(frame, decode_choices=False, scaling=False)
        assert v["Cnt"] == counter and v["B"] == b
        want = e2e.scheme_checksum(spec["scheme"], frame, crc_byte, counter=counter, crc_len=crc_sig.length // 8,
                                   **{k: w for k, w in spec.items() if k != "scheme"})
        assert e2e.get_bits(frame, crc_bits) == want, (name, frame.hex(), hex(want))
        # decode: the right checksum is accepted, one flipped data bit is not.
        bad = bytearray(frame)
        # A data byte (outside the checksum's bytes).
        flip = next(b for b in range(crc_byte + 3, crc_byte + 11) if b % 8 not in {p // 8 for p in crc_bits}) % 8
        bad[flip] ^= 0x04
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


@pytest.mark.parametrize("name", ["C8", "C8R", "S8", "J_Crc", "X_Xor", "P5", "C16", "C32", "W16"])
def test_the_gateways_spec_from_the_scenario_table_checks_what_bsg_hil_encodes(bsg_hil, root, name):
    """The python gateway reads a message's E2E from the scenario's ``[bus.e2e.<Message>]``
    table (spec_from_config): the checksum it computes from that table is the one bsg-hil
    writes, so the gateway's own frames (inject, counter edits) are valid on a vendor's CRC-8."""
    import tomllib
    db = cantools.database.load_file(root / "tests/dbc/e2e_schemes.dbc")
    msg = db.get_message_by_name(name)
    table = tomllib.loads((root / CFG).read_text())["bus"]["e2e"][name]
    spec = e2e.spec_from_config(msg, table, f"{CFG}: [bus.e2e.{name}]")
    rng = random.Random(name + "spec")
    for _ in range(10):
        counter, a = rng.randrange(16), rng.randint(-3000, 3000)
        p = subprocess.run([str(bsg_hil), "dbc", "encode", "--config", CFG, name, f"A={a}", f"Cnt={counter}"],
                           cwd=root, capture_output=True, text=True, check=True)
        frame = bytes.fromhex(p.stdout.strip().split("#")[1])
        assert e2e.frame_crc(spec, frame) == e2e.read_crc(spec, frame), (name, frame.hex())
        # What the gateway writes into a frame it edits is that checksum.
        edited = e2e.write_crc(spec, bytearray(frame))
        assert bytes(edited) == frame, (name, frame.hex(), edited.hex())


def test_crc8_keys_are_checked_by_the_gateway_as_by_bsg_hil(root):
    db = cantools.database.load_file(root / "tests/dbc/e2e_schemes.dbc")
    msg = db.get_message_by_name("C8")
    base = {"scheme": "crc8", "counter": "Cnt", "checksum": "Crc"}
    with pytest.raises(e2e.ConfigError, match="'poly'"):
        e2e.spec_from_config(msg, base, "f.toml")
    with pytest.raises(e2e.ConfigError, match="'reflect': only scheme crc8"):
        e2e.spec_from_config(msg, dict(base, scheme="crc8-autosar", reflect=True), "f.toml")
    with pytest.raises(e2e.ConfigError, match="'negate': only scheme sum"):
        e2e.spec_from_config(msg, dict(base, poly=7, negate=True), "f.toml")


def test_profile_5_on_a_motorola_checksum_is_refused_by_the_gateway_as_by_bsg_hil(bsg_hil, root, tmp_path):
    """Profile 5 sends its CRC low byte first: a Motorola checksum signal is refused on both
    sides, naming the key (it would write the CRC's bytes swapped)."""
    db = cantools.database.load_file(root / "tests/dbc/e2e_schemes.dbc")
    table = {"scheme": "autosar-p5", "counter": "Cnt", "checksum": "Crc", "data_id": 0x1234}
    with pytest.raises(e2e.ConfigError, match="'checksum'.*low byte first"):
        e2e.spec_from_config(db.get_message_by_name("P5M"), table, "f.toml")
    cfg = tmp_path / "p5m.toml"
    cfg.write_text(f'include = "{root / CFG}"\n[bus.e2e.P5M]\nscheme = "autosar-p5"\ncounter = "Cnt"\n'
                   'checksum = "Crc"\ndata_id = 0x1234\n')
    p = subprocess.run([str(bsg_hil), "config", str(cfg)], cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "bus.e2e.P5M.checksum" in p.stderr and "low byte first" in p.stderr, p.stderr


def test_a_negated_sum_makes_the_frames_bytes_sum_to_zero(bsg_hil, root):
    """scheme sum with negate: the checksum is the byte that brings the sum of init, the data
    ID's bytes and every byte of the frame to zero modulo 256 (what such a vendor's receiver
    checks)."""
    p = subprocess.run([str(bsg_hil), "dbc", "encode", "--config", CFG, "S8", "A=-1234", "B=99", "Cnt=9"],
                       cwd=root, capture_output=True, text=True, check=True)
    frame = bytes.fromhex(p.stdout.strip().split("#")[1])
    assert (8 + 0x12 + 0x34 + sum(frame)) % 256 == 0, frame.hex()


@pytest.mark.parametrize("name", ["P1", "P1N", "P2", "P5"])
def test_autosar_profiles_as_encoded_pass_the_autosar_e2e_packages_check(bsg_hil, root, name):
    """Profiles 1 (in alt and nibble data ID modes), 2 and 5 as `bsg-hil dbc encode` writes them
    pass the check of the
    `autosar-e2e` package (ZF's C implementation of the AUTOSAR E2E library: a third one, not
    written here), and a frame with one data bit flipped does not. The test DBC's messages put
    the header where the profiles' defaults do (CRC at byte 0; P1/P2's counter in byte 1's low
    nibble, P5's in byte 2), so the package's default offsets apply."""
    import importlib
    # The package's import name is `e2e`, as this module's bsghil_tools.e2e: by full name.
    p01, p02, p05 = (importlib.import_module(f"e2e.p0{k}") for k in (1, 2, 5))
    spec = SCHEMES[name]
    if name in ("P1", "P1N"):
        mode = p01.E2E_P01_DATAID_ALT if name == "P1" else p01.E2E_P01_DATAID_NIBBLE
        check = lambda f: p01.e2e_p01_check(bytearray(f), spec["data_id"], data_id_mode=mode)  # noqa: E731
    elif name == "P2":
        check = lambda f: p02.e2e_p02_check(f, bytes(spec["data_id_list"]), length=len(f))  # noqa: E731
    else:
        check = lambda f: p05.e2e_p05_check(f, spec["data_id"])  # noqa: E731
    rng = random.Random("autosar-e2e " + name)
    for _ in range(25):
        counter = rng.randrange(15 if name in ("P1", "P1N") else 16 if name == "P2" else 256)
        p = subprocess.run([str(bsg_hil), "dbc", "encode", "--config", CFG, name, f"A={rng.randint(-3000, 3000)}",
                            f"B={rng.randint(0, 60000)}", f"Cnt={counter}"],
                           cwd=root, capture_output=True, text=True, check=True)
        frame = bytes.fromhex(p.stdout.strip().split("#")[1])
        assert check(frame), (name, frame.hex())
        bad = bytearray(frame)
        bad[3] ^= 0x10  # signal A's high byte
        assert not check(bytes(bad)), (name, bad.hex())
        if name == "P1N":
            # The nibble mode's data ID nibble, written by bsg-hil where AUTOSAR puts it; and
            # profile 11 in nibble mode is the same frame.
            assert frame[1] >> 4 == 0xA, frame.hex()
            p11 = importlib.import_module("e2e.p11")
            assert p11.e2e_p11_check(bytearray(frame), spec["data_id"], data_id_mode=p11.E2E_P11_DATAID_NIBBLE)
            # Another data ID's nibble under a CRC made right for it: refused by both.
            wrong = bytearray(frame)
            wrong[1] ^= 0x30
            wrong[0] = e2e.scheme_checksum("autosar-p1", bytes(wrong), 0, counter=counter, data_id=spec["data_id"],
                                           data_id_mode="nibble")
            assert not p11.e2e_p11_check(bytearray(wrong), spec["data_id"], data_id_mode=p11.E2E_P11_DATAID_NIBBLE)
            ident = p.stdout.strip().split("#")[0]
            out = subprocess.run([str(bsg_hil), "dbc", "decode", "--config", CFG, f"{ident}#{frame.hex()}",
                                  f"{ident}#{wrong.hex()}"], cwd=root, capture_output=True, text=True, check=True)
            assert [json.loads(l)["e2e_crc_ok"] for l in out.stdout.splitlines()] == [True, False], out.stdout
