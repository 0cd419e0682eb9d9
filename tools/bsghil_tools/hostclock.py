"""The host's clock, also from inside ``tools/vcan-vm``.

The VM's clock is virtual (QEMU ``-icount shift=0,sleep=off``): while every guest process waits
on host file I/O (the guest's files are the host's, over 9p), QEMU jumps it to the next timer,
so guest time can run far ahead of the host's (three Python starts: 36 s on the host, 1564 s on
the guest clock). Anything that means "this much time has passed" (a timeout, a soak's
minutes) reads this clock instead.

``tools/vcan-vm`` sets ``BSG_HIL_HOST_CLOCK`` to a file on the shared, writable ``target/``
mount: writing it makes the host stamp its modification time with the host's clock. Without the
variable (natively) this is ``time.time()``.
"""

import os
import pathlib
import time


def now() -> float:
    """Seconds on the host's clock (an epoch time: compare two readings, nothing else)."""
    probe = os.environ.get("BSG_HIL_HOST_CLOCK")
    if not probe:
        return time.time()
    path = pathlib.Path(probe)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("t")
    return path.stat().st_mtime
