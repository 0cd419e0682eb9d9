"""The test harness's own waits (tests/python/conftest.py: run, wait, communicate): timeouts on
the host's clock, so that in tools/vcan-vm, whose guest clock jumps ahead while the guest waits
on host file I/O, a timeout still means that much time has passed. Natively and in the VM."""

import os
import pathlib
import subprocess
import sys

import pytest
from conftest import IN_VM, communicate, host_now, read_line, run, wait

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
    # A command whose children hold its pipes (a bench's plant and ECU) is stopped with them:
    # killing the command alone would leave the run waiting for the pipes to close.
    t0 = host_now()
    with pytest.raises(subprocess.TimeoutExpired):
        run(["sh", "-c", "sleep 1000 & sleep 1000"], timeout=3, capture_output=True)
    assert 3 <= host_now() - t0 < 60
    # A READY line that never comes is waited for that long, and the child killed.
    s = subprocess.Popen(SPIN, stdout=subprocess.PIPE, text=True)
    t0 = host_now()
    with pytest.raises(subprocess.TimeoutExpired):
        read_line(s, 3)
    assert 3 <= host_now() - t0 < 60 and wait(s, 60) != 0
    e = subprocess.Popen([sys.executable, "-c", "print('READY', flush=True)"], stdout=subprocess.PIPE, text=True)
    assert read_line(e, 600) == "READY\n" and read_line(e, 600) == "" and wait(e, 60) == 0


HUNG = """
import subprocess
def test_hangs():
    assert subprocess.run(["sleep", "1000"]).returncode == 0
"""


def check_watchdog(tmp_path):
    # A test that waits on a child with no bound is stopped by conftest's watchdog: its stack
    # printed, the child killed, so it fails there in seconds, not in 1000 (nor never).
    (tmp_path / "test_hung.py").write_text(HUNG)
    here = pathlib.Path(__file__).parent
    env = dict(os.environ, BSG_HIL_TEST_TIMEOUT_S="3", PYTHONPATH=str(here))
    t0 = host_now()
    r = run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "conftest", "--rootdir",
             str(tmp_path), "-c", "/dev/null", str(tmp_path / "test_hung.py")],
            timeout=300, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr
    said = r.stdout + r.stderr  # the failure's report holds what the watchdog printed
    assert "watchdog: test_hung.py::test_hangs ran past 3 host seconds" in said, said
    assert "killing" in said and "sleep 1000" in said and "test_hung.py" in said, said
    assert host_now() - t0 < 120


def test_waits_natively(tmp_path):
    if IN_VM:
        pytest.skip("the VM runs test_waits_in_the_vm")
    check_waits()
    check_watchdog(tmp_path)


@pytest.mark.vcan
def test_waits_in_the_vm(tmp_path):
    if not IN_VM:
        pytest.skip("runs inside tools/vcan-vm (tools/test-can)")
    check_waits()
    check_watchdog(tmp_path)
