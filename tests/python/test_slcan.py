"""An slcan adapter (a USB-serial CAN interface such as a CANable or Lawicel in slcan mode) is real
hardware although its netdev has no parent device in sysfs: the ECU on it must treat it as a
physical interface (disarmed without --arm), not as a vcan. Marked `vcan`: in tools/vcan-vm, which
has the slcan module and slcand (can-utils); the serial line is a pty nobody answers, which is all
the kernel needs for the interface."""

import json
import os
import pty
import shutil
import subprocess
import threading
import time

import pytest
from conftest import communicate

pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(not os.environ.get("BSG_HIL_VCAN"), reason="needs the VM's kernel: run in tools/vcan-vm"),
    pytest.mark.skipif(shutil.which("slcand") is None, reason="needs slcand (can-utils)"),
]


@pytest.fixture
def slcan0():
    if subprocess.run(["modprobe", "slcan"], capture_output=True).returncode != 0:
        pytest.skip("no slcan module in this kernel")
    master, slave = pty.openpty()
    stop = threading.Event()

    def drain():  # what the "adapter" is sent is read and dropped
        while not stop.is_set():
            try:
                os.read(master, 4096)
            except OSError:
                return

    threading.Thread(target=drain, daemon=True).start()
    d = subprocess.Popen(["slcand", "-F", "-o", "-c", "-s6", os.ttyname(slave), "slcan0"])
    try:
        deadline = time.monotonic() + 10
        while not os.path.exists("/sys/class/net/slcan0") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert os.path.exists("/sys/class/net/slcan0"), "slcand made no slcan0"
        subprocess.run(["ip", "link", "set", "slcan0", "up"], check=True)
        assert not os.path.exists("/sys/class/net/slcan0/device")  # what fooled the old check
        yield "slcan0"
    finally:
        stop.set()
        d.terminate()
        d.wait(10)
        os.close(master)
        os.close(slave)


def test_an_slcan_adapter_is_a_physical_interface(bsg_hil, root, tmp_path, slcan0):
    p = subprocess.Popen([str(bsg_hil), "ecu", "--config", "config/vendor-inverter.toml", "--iface", slcan0,
                          "--duration-s", "0.2", "--out", str(tmp_path)],
                         cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = communicate(p, 120)
    assert p.returncode == 0, err
    assert "physical interface and no --arm" in err, err
    arming = json.loads((tmp_path / "ecu-report.json").read_text())["node"]["arming"]
    assert arming["mode"] == "unconfirmed" and arming["armed_at_s"] is None, arming
    # ... and a vcan still is none.
    vcan = os.environ["BSG_HIL_VCAN"]
    p = subprocess.run([str(bsg_hil), "ecu", "--config", "config/vendor-inverter.toml", "--iface", vcan,
                        "--duration-s", "0.2", "--out", str(tmp_path / "v")], cwd=root, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0 and "physical interface" not in p.stderr, p.stderr
    arming = json.loads((tmp_path / "v" / "ecu-report.json").read_text())["node"]["arming"]
    assert arming["mode"] == "not-required", arming
