"""The test harness's own waits (tests/python/conftest.py: run, wait, communicate): timeouts on
the host's clock, so that in tools/vcan-vm, whose guest clock jumps ahead while the guest waits
on host file I/O, a timeout still means that much time has passed. Natively and in the VM."""

import subprocess
import sys

import pytest
from conftest import IN_VM, communicate, host_now, run, wait

SPIN = [sys.executable, "-c", "while True: pass"]


def check_waits():
    # A process that never ends is stopped at its timeout on the host's clock, not before and
    # not much after (a slow host may take a few seconds to kill and reap).
    t0 = host_now()
    with pytest.raises(subprocess.TimeoutExpired):
        run(SPIN, timeout=3)
    assert 3 <= host_now() - t0 < 60
    p = subprocess.Popen(SPIN)
    t0 = host_now()
    with pytest.raises(subprocess.TimeoutExpired):
        wait(p, 2)
    assert 2 <= host_now() - t0 < 60 and p.poll() is None  # wait leaves it running, as Popen.wait
    p.kill()
    assert wait(p, 60) != 0
    # One that ends gives its output and exit code, as subprocess.run.
    q = run([sys.executable, "-c", "import sys; print(sys.stdin.read().upper()); sys.exit(3)"],
            timeout=600, capture_output=True, text=True, input="bench")
    assert (q.returncode, q.stdout) == (3, "BENCH\n")
    with pytest.raises(subprocess.CalledProcessError):
        run([sys.executable, "-c", "raise SystemExit(1)"], timeout=600, check=True)
    r = subprocess.Popen([sys.executable, "-c", "print('ok')"], stdout=subprocess.PIPE, text=True)
    assert communicate(r, 600) == ("ok\n", None)


def test_waits_natively():
    if IN_VM:
        pytest.skip("the VM runs test_waits_in_the_vm")
    check_waits()


@pytest.mark.vcan
def test_waits_in_the_vm():
    if not IN_VM:
        pytest.skip("runs inside tools/vcan-vm (tools/test-can)")
    check_waits()
