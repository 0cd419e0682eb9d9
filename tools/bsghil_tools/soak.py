"""Soak: ``bsg-hil bench`` in a loop for a number of minutes (of the host's clock, also inside
tools/vcan-vm: bsghil_tools.hostclock), with each run's exit, the peak
memory (RSS, from the processes' reports) and the missed deadlines of both processes.

    python -m bsghil_tools.soak --minutes 5 --bsg-hil target/release/bsg-hil \\
        --scenario config/engine-start.toml --out target/soak [-- bench options]

Exit 1 if any run fails or a process's peak memory grows past the first run's by more than
10 % + 2 MiB; ``soak.json`` in ``--out`` holds every run.
"""

import argparse
import json
import pathlib
import shutil
import subprocess
import sys

from bsghil_tools import hostclock

GROWTH = 1.10
SLACK_KIB = 2048


def run_once(bsg_hil, scenario, out, extra):
    shutil.rmtree(out, ignore_errors=True)
    t = hostclock.now()
    p = subprocess.run([bsg_hil, "bench", scenario, "--out", str(out), *extra], capture_output=True, text=True)
    r = {"exit": p.returncode, "wall_s": round(hostclock.now() - t, 2)}
    for proc in ("plant", "ecu"):
        f = out / f"{proc}-report.json"
        if f.exists():
            rep = json.loads(f.read_text())
            r[proc] = {"max_rss_kib": rep.get("max_rss_kib", 0), "missed": rep["timing"]["missed_deadlines"],
                       "cycles": rep["timing"]["cycles"], "exit": rep["exit"]}
    if p.returncode != 0:
        r["stderr"] = p.stderr[-2000:]
    return r


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m bsghil_tools.soak", description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, required=True)
    ap.add_argument("--bsg-hil", required=True)
    ap.add_argument("--scenario", default="config/engine-start.toml")
    ap.add_argument("--out", default="target/soak")
    ap.add_argument("extra", nargs="*", help="options for bsg-hil bench (after --)")
    a = ap.parse_args(argv)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    deadline = hostclock.now() + 60 * a.minutes  # minutes of host time, also in the VM
    runs, problems = [], []
    print(f"{'run':>4} {'exit':>4} {'wall s':>7} {'plant RSS MiB':>14} {'missed':>7} {'ecu RSS MiB':>12} {'missed':>7}", flush=True)
    while hostclock.now() < deadline or not runs:
        r = run_once(a.bsg_hil, a.scenario, out / "run", a.extra)
        runs.append(r)
        p, e = r.get("plant", {}), r.get("ecu", {})
        print(f"{len(runs):>4} {r['exit']:>4} {r['wall_s']:>7} {p.get('max_rss_kib', 0) / 1024:>14.1f} {p.get('missed', '-'):>7} "
              f"{e.get('max_rss_kib', 0) / 1024:>12.1f} {e.get('missed', '-'):>7}", flush=True)
        if r["exit"] != 0:
            problems.append(f"run {len(runs)} exited {r['exit']}: {r.get('stderr', '')}")
        for proc in ("plant", "ecu"):
            first = runs[0].get(proc, {}).get("max_rss_kib", 0)
            now = r.get(proc, {}).get("max_rss_kib", 0)
            if first and now > first * GROWTH + SLACK_KIB:
                problems.append(f"run {len(runs)}: {proc} peak memory {now} KiB, first run {first} KiB")
    missed = sum(r.get(p, {}).get("missed", 0) for r in runs for p in ("plant", "ecu"))
    summary = {"runs": len(runs), "failed": sum(r["exit"] != 0 for r in runs), "missed_deadlines": missed,
               "minutes": a.minutes, "problems": problems, "each": runs}
    (out / "soak.json").write_text(json.dumps(summary, indent=1))
    print(f"soak: {len(runs)} runs in {a.minutes} min, {summary['failed']} failed, {missed} missed deadlines in all; "
          f"{out / 'soak.json'}", flush=True)
    for pr in problems:
        print(f"soak: {pr}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
