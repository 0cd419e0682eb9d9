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

Nothing waits without a bound: `run` starts each command in a session of its own and, on
expiry, kills that whole process group (a bench's plant and ECU hold its pipes too); a child's
READY line is read with `read_line`; and a watchdog (`BSG_HIL_TEST_TIMEOUT_S` host seconds a
test, default 900) prints every thread's stack and kills the test's processes, so a
hang is a failed test with its place named, not a CI run that never ends.
"""

import faulthandler
import os
import pathlib
import signal
import subprocess
import sys
import threading

import can
import pytest
from bsghil_tools import hostclock

ROOT = pathlib.Path(__file__).resolve().parents[2]
IN_VM = bool(os.environ.get("BSG_HIL_IN_VM"))
host_now = hostclock.now
_HOST_TIMED = bool(os.environ.get("BSG_HIL_HOST_CLOCK"))  # set by tools/vcan-vm


def kill_tree(p: subprocess.Popen):
    """SIGKILL to the process and, if it leads its own process group (`run` starts it so), to
    everything it started."""
    try:
        if os.getpgid(p.pid) == p.pid:
            os.killpg(p.pid, signal.SIGKILL)
            return
    except (ProcessLookupError, PermissionError):
        pass
    p.kill()


def _drain(p: subprocess.Popen):
    """What a killed process left in its pipes; bounded, in case something outside its process
    group still holds them (then the pipes are closed unread)."""
    try:
        return p.communicate(timeout=10)
    except (subprocess.TimeoutExpired, ValueError):
        for f in (p.stdout, p.stderr):
            if f:
                f.close()
        p.wait()
        return None, None


def communicate(p: subprocess.Popen, timeout: float, input=None):
    """p.communicate with a timeout in host seconds; on expiry the process (and its process
    group, if it leads one) is killed and TimeoutExpired raised with what it printed, as
    subprocess.run does."""
    end = host_now() + timeout
    while True:
        try:
            return p.communicate(input, timeout=1.0 if _HOST_TIMED else timeout)
        except subprocess.TimeoutExpired:
            input = None  # communicate keeps what it has not written yet, and all output read
            if not _HOST_TIMED or host_now() > end:
                kill_tree(p)
                out, err = _drain(p)
                raise subprocess.TimeoutExpired(p.args, timeout, output=out, stderr=err) from None


def read_line(p: subprocess.Popen, timeout: float, stream: str = "stdout") -> str:
    """One line of a child's pipe (its READY, say), waiting at most ``timeout`` host seconds;
    on expiry the child is killed and TimeoutExpired raised. '' if it closed the pipe."""
    box = []
    reader = threading.Thread(target=lambda: box.append(getattr(p, stream).readline()), daemon=True)
    reader.start()
    end = host_now() + timeout
    while True:
        reader.join(1.0)
        if not reader.is_alive():
            return box[0]
        if host_now() > end:
            kill_tree(p)
            raise subprocess.TimeoutExpired(p.args, timeout, output=f"no line on its {stream}")


def stop_and_read(p: subprocess.Popen, stream: str = "stderr") -> str:
    """For a failure message: the child stopped (killed if it still runs), and what it wrote."""
    if p.poll() is None:
        kill_tree(p)
    try:
        return p.communicate(timeout=10)[1 if stream == "stderr" else 0] or ""
    except (subprocess.TimeoutExpired, ValueError) as e:
        return f"(its {stream} could not be read: {e})"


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
    kw.setdefault("start_new_session", True)  # its children die with it on a timeout
    with subprocess.Popen(args, **kw) as p:
        out, err = communicate(p, timeout, input)
    cp = subprocess.CompletedProcess(p.args, p.returncode, out, err)
    if check:
        cp.check_returncode()
    return cp


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (from /proc), children first."""
    children = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


TEST_TIMEOUT_S = float(os.environ.get("BSG_HIL_TEST_TIMEOUT_S", "900"))


@pytest.fixture(autouse=True)
def _watchdog(request):
    """A test that runs past TEST_TIMEOUT_S host seconds has every thread's stack printed and
    all its processes killed, so whatever it waits on returns and it fails there; if it still
    does not return in a minute, pytest exits with 3."""
    done = threading.Event()

    def watch():
        end = host_now() + TEST_TIMEOUT_S
        while not done.wait(5.0):
            if host_now() > end:
                break
        else:
            return
        print(f"\nwatchdog: {request.node.nodeid} ran past {TEST_TIMEOUT_S:.0f} host seconds "
              "(BSG_HIL_TEST_TIMEOUT_S); its stacks, then its processes killed:", file=sys.stderr, flush=True)
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        for pid in descendants(os.getpid()):
            try:
                with open(f"/proc/{pid}/cmdline", "rb") as f:
                    cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
                print(f"watchdog: killing {pid}: {cmd[:200]}", file=sys.stderr, flush=True)
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        end = host_now() + 60
        while not done.wait(5.0):
            if host_now() > end:
                print("watchdog: the test did not return after its processes were killed; stopping pytest",
                      file=sys.stderr, flush=True)
                os._exit(3)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    try:
        yield
    finally:
        done.set()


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
