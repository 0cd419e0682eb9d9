"""Shared fixtures: the project root, the bsg-hil binary (built by tools/test before pytest), and
the bus the bus tests run on.

The bus: `BSG_HIL_BUS` if set (`udp:GROUP:PORT`, python-can's udp_multicast: natively on any
host), else the SocketCAN interface `BSG_HIL_VCAN` (inside tools/vcan-vm). Tests marked `bus` run
on either; tests marked `vcan` need SocketCAN itself (can-utils, kernel timestamps under the VM's
deterministic clock, the gateway) and skip without it.

Waiting on a process: `run`, `wait` and `communicate` below, not subprocess's own timeouts. In
tools/vcan-vm the guest's clock is virtual (QEMU `-icount sleep=off`): while every guest process
waits on host file I/O (the guest's files are the host's, over 9p), QEMU jumps the guest clock to
the next timer, so a guest-time timeout can expire with almost no time having passed (measured:
three Python starts took 36 s on the host and 1564 s on the guest clock). There the timeouts are
measured on the host's clock instead (bsghil_tools.hostclock); natively they are subprocess's.
"""

import os
import pathlib
import subprocess

import can
import pytest
from bsghil_tools import hostclock

ROOT = pathlib.Path(__file__).resolve().parents[2]
IN_VM = bool(os.environ.get("BSG_HIL_IN_VM"))
host_now = hostclock.now
_HOST_TIMED = bool(os.environ.get("BSG_HIL_HOST_CLOCK"))  # set by tools/vcan-vm


def communicate(p: subprocess.Popen, timeout: float, input=None):
    """p.communicate with a timeout in host seconds; on expiry the process is killed and
    TimeoutExpired raised, as subprocess.run does."""
    if not _HOST_TIMED:
        try:
            return p.communicate(input, timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            raise
    end = host_now() + timeout
    while True:
        try:
            return p.communicate(input, timeout=1.0)
        except subprocess.TimeoutExpired:
            input = None  # communicate keeps what it has not written yet, and all output read
            if host_now() > end:
                p.kill()
                p.communicate()
                raise subprocess.TimeoutExpired(p.args, timeout) from None


def wait(p: subprocess.Popen, timeout: float) -> int:
    """p.wait with a timeout in host seconds (the process is left running on expiry, as p.wait)."""
    if not _HOST_TIMED:
        return p.wait(timeout=timeout)
    end = host_now() + timeout
    while True:
        try:
            return p.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            if host_now() > end:
                raise subprocess.TimeoutExpired(p.args, timeout) from None


def run(args, timeout: float, check: bool = False, capture_output: bool = False, input=None, **kw):
    """subprocess.run with its timeout in host seconds."""
    if capture_output:
        kw["stdout"] = kw["stderr"] = subprocess.PIPE
    if input is not None:
        kw["stdin"] = subprocess.PIPE
    with subprocess.Popen(args, **kw) as p:
        out, err = communicate(p, timeout, input)
    cp = subprocess.CompletedProcess(p.args, p.returncode, out, err)
    if check:
        cp.check_returncode()
    return cp


@pytest.fixture(scope="session")
def root() -> pathlib.Path:
    return ROOT


@pytest.fixture(scope="session")
def bsg_hil() -> pathlib.Path:
    exe = pathlib.Path(os.environ.get("BSG_HIL", ROOT / "target" / "release" / "bsg-hil"))
    if not exe.exists():
        subprocess.run(["cargo", "build", "--release", "--quiet"], cwd=ROOT, check=True)
    return exe


def bus_spec():
    """The bench bus as bsg-hil names it, or None."""
    spec = os.environ.get("BSG_HIL_BUS", "")
    if spec:
        return spec
    iface = os.environ.get("BSG_HIL_VCAN", "")
    if iface and os.path.exists(f"/sys/class/net/{iface}"):
        return f"socketcan:{iface}"
    return None


def python_can_bus(spec):
    """A python-can bus on the same bus as bsg-hil's spec."""
    kind, _, rest = spec.partition(":")
    if kind == "udp":
        group, _, port = rest.partition(":")
        return can.Bus(interface="udp_multicast", channel=group or "239.74.163.2", port=int(port or 43113))
    return can.Bus(interface="socketcan", channel=rest)


def log_label(spec):
    """The channel name bsg-hil bench writes in candump.log for a bus."""
    kind, _, rest = spec.partition(":")
    return f"udp{rest.partition(':')[2] or 43113}" if kind == "udp" else rest


@pytest.fixture(scope="session")
def bus():
    spec = bus_spec()
    if spec is None:
        pytest.skip("needs a bus: BSG_HIL_BUS=udp:239.74.163.2:PORT (any host), or BSG_HIL_VCAN with "
                    "vcan up (tools/vcan-vm tools/test-can)")
    return spec


@pytest.fixture(scope="session")
def in_vm() -> bool:
    return IN_VM
