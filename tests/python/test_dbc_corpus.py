"""cantools' own test corpus: every DBC file that cantools loads, bsg-hil loads too (UTF-8 and
Windows-1252 files alike: cantools' `cp1252.dbc` is CANdb++-style Windows-1252 text).

The corpus is not committed here: the test takes it from the cantools source distribution on
PyPI (the version installed in the venv), into target/, once; without PyPI it skips.
"""

import pathlib
import subprocess
import sys
import tarfile

import cantools
import pytest


@pytest.fixture(scope="module")
def corpus(root):
    base = root / "target" / "cantools-corpus"
    ver = cantools.__version__
    files = base / f"cantools-{ver}" / "tests" / "files" / "dbc"
    if not files.is_dir():
        base.mkdir(parents=True, exist_ok=True)
        p = subprocess.run([sys.executable, "-m", "pip", "download", f"cantools=={ver}", "--no-binary", ":all:",
                            "--no-deps", "-q", "-d", str(base)], capture_output=True, text=True)
        if p.returncode != 0:
            pytest.skip(f"cannot fetch the cantools {ver} sdist from PyPI: {p.stderr.strip()[-200:]}")
        with tarfile.open(base / f"cantools-{ver}.tar.gz") as t:
            members = [m for m in t.getmembers() if "/tests/files/dbc/" in m.name and m.isfile()]
            t.extractall(base, members=members, filter="data")
    return sorted(files.glob("*.dbc"))


def test_every_dbc_cantools_loads_loads(bsg_hil, corpus):
    loaded, failed = 0, []
    names = {p.name for p in corpus}
    assert "cp1252.dbc" in names and len(corpus) > 50
    for f in corpus:
        try:
            cantools.database.load_file(f)
        except Exception:
            continue  # files cantools refuses are not the claim
        loaded += 1
        p = subprocess.run([str(bsg_hil), "dbc", "check", "--json", str(f)], capture_output=True, text=True)
        if p.returncode != 0:
            failed.append(f"{f.name}: {p.stderr.strip()}")
    print(f"\ncantools corpus: {len(corpus)} files, cantools loads {loaded}, bsg-hil refuses {len(failed)}")
    assert not failed, "\n".join(failed)


def _mux_values(m):
    """Every multiplexor value of message ``m``'s signal tree, by switch name."""
    ids = {}

    def walk(node):
        if isinstance(node, dict):
            for k, v in node.items():
                ids.setdefault(k, set()).update(v.keys())
                for sub in v.values():
                    walk(sub)
        elif isinstance(node, list):
            for x in node:
                walk(x)

    walk(m.signal_tree)
    return ids


def test_multiplexed_messages_decode_as_cantools_decodes_them(bsg_hil, corpus):
    """Simple, range (SG_MUL_VAL_ 8-8, 16-16), several and cascaded multiplexors: for frames
    cantools encodes with each switch at each of its values and the other signals random, the
    signals bsg-hil decodes (which are present, and their values) are cantools'."""
    import random

    rng = random.Random(7)
    files = checked = 0
    bad = []
    for f in corpus:
        try:
            db = cantools.database.load_file(f)
        except Exception:
            continue
        msgs = [m for m in db.messages if m.is_multiplexed()]
        if not msgs:
            continue
        files += 1
        frames = []
        for m in msgs:
            ids = _mux_values(m)
            for _ in range(20):
                d = {}
                for s in m.signals:
                    if s.name in ids:
                        d[s.name] = rng.choice(sorted(ids[s.name]))
                    elif s.is_float:
                        d[s.name] = rng.uniform(-1000, 1000)
                    else:
                        lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
                        d[s.name] = rng.randint(lo, hi)
                try:
                    data = m.encode(d, scaling=False, strict=False, padding=False)
                except Exception:
                    continue
                frames.append((m, data))
        ident = lambda m: ("%08X" if m.is_extended_frame else "%03X") % m.frame_id
        text = "".join(f"(1.000000) can0 {ident(m)}{'##0' if m.is_fd else '#'}{d.hex().upper()}\n" for m, d in frames)
        p = subprocess.run([str(bsg_hil), "dbc", "decode", "--dbc", str(f)], input=text, capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
        for (m, d), line in zip(frames, p.stdout.splitlines(), strict=True):
            ours = __import__("json").loads(line)["signals"]
            theirs = m.decode(d, decode_choices=False)
            checked += 1
            same = set(ours) == set(theirs) and all(
                abs(float(theirs[k]) - ours[k]) <= 1e-9 * max(1.0, abs(float(theirs[k]))) for k in theirs)
            if not same:
                bad.append(f"{f.name} {m.name} {d.hex()}: ours {ours}, cantools {theirs}")
    print(f"\nmultiplexed messages: {checked} frames of {files} files")
    assert files >= 10 and checked > 500, (files, checked)
    assert not bad, "\n".join(bad[:10])
