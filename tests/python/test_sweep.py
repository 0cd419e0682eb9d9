"""`bsg-hil sweep`: a 2 x 3 x 4 grid gives 24 rows, each equal to the summary `bsg-hil sim`
writes for its point; the shards 1/3, 2/3, 3/3 merged equal the unsharded run byte for byte;
two threads take at most 0.6 of one thread's wall time (measured alternately in one run);
merge refuses what does not belong together; bad grids and bad points stop before any run."""

import csv
import io
import json
import re
import statistics
import subprocess

GRID = "tests/sweep/grid-2x3x4.toml"


def sweep(bsg_hil, root, out, *args, check=True):
    p = subprocess.run([str(bsg_hil), "sweep", "config/engine-start.toml", "--grid", GRID, "--out", str(out), *args],
                       cwd=root, capture_output=True, text=True, timeout=600)
    if check:
        assert p.returncode == 0, p.stdout + p.stderr
    return p


def rows(path):
    return list(csv.DictReader(io.StringIO(path.read_text())))


def test_a_grid_gives_a_row_per_point_equal_to_the_sims_summary(bsg_hil, root, tmp_path):
    sweep(bsg_hil, root, tmp_path / "all", "--jobs", "2")
    r = rows(tmp_path / "all" / "results.csv")
    assert len(r) == 24
    assert [int(x["index"]) for x in r] == list(range(24))
    # The first axis varies slowest, the range's four values both ends included.
    assert {x["ecu.tuning"] for x in r[:12]} == {"stiff"} and {x["ecu.tuning"] for x in r[12:]} == {"active-damping"}
    assert [float(x["ecu.loop_delay_s"]) for x in r[:4]] == [0.0005, 0.001, 0.0015, 0.002]
    assert len({(x["ecu.tuning"], x["belt.stiffness_n_m"], x["ecu.loop_delay_s"]) for x in r}) == 24
    assert "realtime_factor" not in r[0]  # a wall-clock figure is no result of the point
    # Independent of the sweep's code path: `sim` at two points, its summary.json.
    res = json.loads((tmp_path / "all" / "results.json").read_text())
    for k in (5, 19):
        row = res["rows"][k]
        sets = [a for s in row["set"] for a in ("--set", s)]
        subprocess.run([str(bsg_hil), "sim", "config/engine-start.toml", *sets, "--out", str(tmp_path / f"sim{k}")],
                       cwd=root, check=True, capture_output=True)
        s = json.loads((tmp_path / f"sim{k}" / "summary.json").read_text())
        assert s["tuning"]["kind"] == row["params"][0][1].strip('"')
        for key in ("start_vibration_nm", "t_750rpm_s", "omega0_rad_s", "peak_belt_torque_nm"):
            assert row["summary"][key] == s[key], key
        assert row["summary"]["tuning.kc_nms_rad"] == s["tuning"]["kc_nms_rad"]
        assert row["summary"]["vibration.belt_nm.start"] == s["vibration"]["belt_nm"]["start"]
        assert float(r[k]["start_vibration_nm"]) == s["start_vibration_nm"]


def test_shards_merged_equal_the_whole_grid_byte_for_byte(bsg_hil, root, tmp_path):
    sweep(bsg_hil, root, tmp_path / "all")
    for i in (1, 2, 3):
        p = sweep(bsg_hil, root, tmp_path / f"s{i}", "--shard", f"{i}/3", "--jobs", "1")
        assert "shard %d/3 of a 24-point grid: 8 runs" % i in p.stdout
        assert len(rows(tmp_path / f"s{i}" / "results.csv")) == 8
    m = subprocess.run([str(bsg_hil), "sweep", "merge", str(tmp_path / "s3"), str(tmp_path / "s1"), str(tmp_path / "s2"),
                        "--out", str(tmp_path / "merged")], cwd=root, capture_output=True, text=True)
    assert m.returncode == 0, m.stderr
    for f in ("results.csv", "results.json"):
        assert (tmp_path / "merged" / f).read_bytes() == (tmp_path / "all" / f).read_bytes(), f
    # A shard missing: refused (exit 2), saying how many points; --partial writes what there is.
    m = subprocess.run([str(bsg_hil), "sweep", "merge", str(tmp_path / "s1"), str(tmp_path / "s2"),
                        "--out", str(tmp_path / "m2")], cwd=root, capture_output=True, text=True)
    assert m.returncode == 2 and "8 of 24 points are in none of the inputs" in m.stderr, m.stderr
    m = subprocess.run([str(bsg_hil), "sweep", "merge", str(tmp_path / "s1"), str(tmp_path / "s2"), "--partial",
                        "--out", str(tmp_path / "m2")], cwd=root, capture_output=True, text=True)
    assert m.returncode == 0 and len(rows(tmp_path / "m2" / "results.csv")) == 16
    # A row that differs between two inputs, and a shard of another sweep: refused.
    j = json.loads((tmp_path / "s1" / "results.json").read_text())
    j["rows"][0]["summary"]["start_vibration_nm"] += 1.0
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "results.json").write_text(json.dumps(j))
    m = subprocess.run([str(bsg_hil), "sweep", "merge", str(tmp_path / "all"), str(tmp_path / "bad"),
                        "--out", str(tmp_path / "m3")], cwd=root, capture_output=True, text=True)
    assert m.returncode == 2 and "point 0 is in" in m.stderr, m.stderr
    other = sweep(bsg_hil, root, tmp_path / "other", "--set", "ecu.d2=0.45", "--shard", "2/3")
    assert other.returncode == 0
    m = subprocess.run([str(bsg_hil), "sweep", "merge", str(tmp_path / "s1"), str(tmp_path / "other"),
                        "--out", str(tmp_path / "m4")], cwd=root, capture_output=True, text=True)
    assert m.returncode == 2 and "not the same sweep" in m.stderr and "--set" in m.stderr, m.stderr


def test_shards_of_a_scenario_edited_between_them_are_refused(bsg_hil, root, tmp_path):
    # The same path, --set and grid, but the file (or its DBC) changed between the shards: the
    # rows would mix two plants. results.json carries a fingerprint of what the scenario
    # amounts to; merge compares it.
    sc = tmp_path / "edited.toml"
    sc.write_text(f'include = "{root}/config/engine-start.toml"\n')
    grid = tmp_path / "grid.toml"
    grid.write_text('[[axis]]\nkey = "ecu.tuning"\nvalues = ["stiff", "active-damping"]\n')

    def shard(i, out):
        p = subprocess.run([str(bsg_hil), "sweep", str(sc), "--grid", str(grid), "--shard", f"{i}/2", "--jobs", "1",
                            "--out", str(out)], cwd=root, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stdout + p.stderr
        return json.loads((out / "results.json").read_text())["scenario_fingerprint"]

    f1 = shard(1, tmp_path / "a1")
    f2 = shard(2, tmp_path / "a2")
    assert f1 == f2 and len(f1) == 16
    m = subprocess.run([str(bsg_hil), "sweep", "merge", str(tmp_path / "a1"), str(tmp_path / "a2"),
                        "--out", str(tmp_path / "ok")], cwd=root, capture_output=True, text=True)
    assert m.returncode == 0, m.stderr
    # The same file named another way (relative to another working directory): the same
    # scenario, merged.
    sub = tmp_path / "sub"
    sub.mkdir()
    p = subprocess.run([str(bsg_hil), "sweep", "../edited.toml", "--grid", str(grid), "--shard", "2/2", "--jobs", "1",
                        "--out", str(tmp_path / "r2")], cwd=sub, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    m = subprocess.run([str(bsg_hil), "sweep", "merge", str(tmp_path / "a1"), str(tmp_path / "r2"),
                        "--out", str(tmp_path / "ok2")], cwd=root, capture_output=True, text=True)
    assert m.returncode == 0, m.stderr
    assert (tmp_path / "ok2" / "results.csv").read_bytes() == (tmp_path / "ok" / "results.csv").read_bytes()
    sc.write_text(sc.read_text() + "[belt]\ndamping_n_s_m = 9.0\n")
    assert shard(2, tmp_path / "b2") != f1
    m = subprocess.run([str(bsg_hil), "sweep", "merge", str(tmp_path / "a1"), str(tmp_path / "b2"),
                        "--out", str(tmp_path / "bad")], cwd=root, capture_output=True, text=True)
    assert m.returncode == 2 and "not the same sweep" in m.stderr and "content" in m.stderr, m.stderr
    assert not (tmp_path / "bad" / "results.csv").exists()


def test_two_threads_take_at_most_six_tenths_of_one(bsg_hil, root, tmp_path):
    """The runs' wall time (as sweep-run.json reports it, loading excluded), one and two threads
    alternately (which first alternates too), five times each in one sitting; the median ratio
    must be at most 0.6. Longer runs (10 s simulated: the offline core is fast enough that 4 s runs left the per-point set-up a third of the time) so the work, not the pool, is measured. The
    machine is shared (a neighbour on one of the two cores makes two threads no faster): up to
    three sittings, every one printed; one at or under 0.6 passes."""
    medians = []
    for sitting in range(3):
        ratios = []
        for k in range(5):
            t = {}
            for jobs in ("1", "2") if k % 2 == 0 else ("2", "1"):
                out = tmp_path / f"j{jobs}-{sitting}-{k}"
                sweep(bsg_hil, root, out, "--jobs", jobs, "--set", "scenario.duration_s=10")
                t[jobs] = json.loads((out / "sweep-run.json").read_text())["wall_s"]
            ratios.append(t["2"] / t["1"])
            print(f"sitting {sitting}: jobs 1 {t['1']:.3f} s, jobs 2 {t['2']:.3f} s, ratio {t['2'] / t['1']:.2f}")
        medians.append(statistics.median(ratios))
        if medians[-1] <= 0.6:
            break
    assert min(medians) <= 0.6, medians


def test_bad_grids_and_points_stop_before_any_run(bsg_hil, root, tmp_path):
    g = tmp_path / "g.toml"
    g.write_text('[[axis]]\nkey = "belt.stiffness_n_m"\nrange = { from = 1, to = 2, steps = 1 }\n')
    p = subprocess.run([str(bsg_hil), "sweep", "config/engine-start.toml", "--grid", str(g), "--out", str(tmp_path / "o")],
                       cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "g.toml: axis[0].range.steps" in p.stderr, p.stderr
    g.write_text('[[axis]]\nkey = "belt.stiffness_n_m"\nvalues = [47520, -1]\n')
    p = subprocess.run([str(bsg_hil), "sweep", "config/engine-start.toml", "--grid", str(g), "--out", str(tmp_path / "o")],
                       cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "point 1 (belt.stiffness_n_m=-1)" in p.stderr and "belt.stiffness_n_m" in p.stderr, p.stderr
    assert not (tmp_path / "o" / "results.csv").exists()
    g.write_text('[[axis]]\nkey = "belt.no_such_key"\nvalues = [1]\n')
    p = subprocess.run([str(bsg_hil), "sweep", "config/engine-start.toml", "--grid", str(g), "--out", str(tmp_path / "o")],
                       cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "no_such_key" in p.stderr, p.stderr
    p = subprocess.run([str(bsg_hil), "sweep", "config/engine-start.toml", "--grid", GRID, "--shard", "4/3"],
                       cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "--shard 4/3" in p.stderr
    # Every bad point is told and counted, not only the first.
    g.write_text('[[axis]]\nkey = "belt.stiffness_n_m"\nvalues = [-1, 47520, -2]\n'
                 '[[axis]]\nkey = "ecu.d2"\nvalues = [0.5, 0.4]\n')
    p = subprocess.run([str(bsg_hil), "sweep", "config/engine-start.toml", "--grid", str(g), "--out", str(tmp_path / "o")],
                       cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "4 of the shard's 6 points failed" in p.stderr, p.stderr
    assert p.stderr.count("bsg-hil: sweep: point") == 4, p.stderr
    p = subprocess.run([str(bsg_hil), "sweep", "config/engine-start.toml", "--grid", GRID, "--jobs", "0"],
                       cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "--jobs 0" in p.stderr, p.stderr


def test_a_fault_file_that_tests_nothing_fails_its_point(bsg_hil, root, tmp_path):
    # bad-crc.toml breaks ECU_TorqueReq, which the vendor's ECU does not send: as `sim --faults`,
    # the point fails before it runs (exit 2) naming the fault, instead of a row "accounted"
    # with 0 events.
    g = tmp_path / "g.toml"
    g.write_text(f'[[axis]]\nkey = "faults"\nvalues = ["{root}/tests/faults/bad-crc.toml"]\n')
    p = subprocess.run([str(bsg_hil), "sweep", "config/vendor-inverter.toml", "--grid", str(g), "--out", str(tmp_path / "o")],
                       cwd=root, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "bad-crc.toml" in p.stderr and "would never meet a frame" in p.stderr and "ECU_TorqueReq" in p.stderr, p.stderr
    assert not (tmp_path / "o" / "results.csv").exists()


def grid_and_plot(bsg_hil, root, tmp_path, name, grid, y):
    """Runs the engine start over `grid` (a grid file's text) into tmp_path/name and plots `y`
    against the belt stiffness, a line per tuning; both must succeed. The run's directory."""
    g, out = tmp_path / f"{name}.toml", tmp_path / name
    g.write_text(grid)
    p = subprocess.run([str(bsg_hil), "sweep", "config/engine-start.toml", "--grid", str(g), "--out", str(out)],
                       cwd=root, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    p = subprocess.run([str(bsg_hil), "sweep", "plot", str(out), "--y", y, "--x", "belt.stiffness_n_m",
                        "--by", "ecu.tuning"], cwd=root, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return out


def legend_clear(svg, n_points):
    """No data point of a sweep plot under (or within 3 px of) its legend's box."""
    box = re.search(r'<rect x="(\d+)" y="(\d+)" width="(\d+)" height="(\d+)" opacity="1" fill="none" '
                    r'stroke="#000000"/>', svg)
    assert box, svg
    bx, by, bw, bh = map(int, box.groups())
    points = [(int(x), int(y)) for x, y in re.findall(r'<circle cx="(-?\d+)" cy="(-?\d+)" r="3"', svg)]
    assert len(points) == n_points, points
    for x, y in points:
        assert not (bx - 3 <= x <= bx + bw + 3 and by - 3 <= y <= by + bh + 3), ((x, y), (bx, by, bw, bh))


def test_a_fault_axis_and_a_plot(bsg_hil, root, tmp_path):
    """A `faults` axis runs each fault file offline (sim --faults) and adds its account; a plot of
    a summary key against one parameter, one line per value of another."""
    import os
    g = tmp_path / "g.toml"
    # Relative to the grid file, as the README says.
    faults = os.path.relpath(root / "tests" / "faults", tmp_path)
    g.write_text(f'[[axis]]\nkey = "faults"\nvalues = ["{faults}/bad-crc.toml", "{faults}/single-drop-speed.toml"]\n'
                 '[[axis]]\nkey = "ecu.tuning"\nvalues = ["stiff", "active-damping"]\n')
    p = subprocess.run([str(bsg_hil), "sweep", "config/engine-start.toml", "--grid", str(g), "--out", str(tmp_path / "f")],
                       cwd=root, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    r = rows(tmp_path / "f" / "results.csv")
    assert len(r) == 4
    for x in r:
        assert x["faults.accounted"] == "true" and x["faults.unexplained"] == "0" and int(x["faults.events"]) > 0, x
    row0 = json.loads((tmp_path / "f" / "results.json").read_text())["rows"][0]
    assert row0["params"][0][0] == "faults" and row0["set"] == ['ecu.tuning="stiff"']  # no --set for the file
    assert int(r[0]["faults.rejections"]) > 0  # bad-crc's frames were rejected
    # The plot: start vibration against belt stiffness, a line per tuning, the delay held.
    d = tmp_path / "all"
    sweep(bsg_hil, root, d)
    p = subprocess.run([str(bsg_hil), "sweep", "plot", str(d), "--y", "start_vibration_nm", "--x", "belt.stiffness_n_m",
                        "--by", "ecu.tuning", "--where", "ecu.loop_delay_s=0.001"], cwd=root, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    svg = (d / "plot-start_vibration_nm.svg").read_text()
    assert "ecu.tuning = stiff" in svg and "ecu.tuning = active-damping" in svg
    legend_clear(svg, 6)
    # A grid whose top-right point sat under the legend's box (active damping's start at the
    # stiffest belt is its slowest): the plot leaves headroom above the data for the legend.
    h = grid_and_plot(bsg_hil, root, tmp_path, "h",
                      '[[axis]]\nkey = "ecu.tuning"\nvalues = ["stiff", "active-damping"]\n'
                      '[[axis]]\nkey = "belt.stiffness_n_m"\nrange = { from = 30000, to = 90000, steps = 4 }\n',
                      "t_750rpm_s")
    legend_clear((h / "plot-t_750rpm_s.svg").read_text(), 8)
    p = subprocess.run([str(bsg_hil), "sweep", "plot", str(d), "--y", "start_vibration_nm", "--x", "belt.stiffness_n_m"],
                       cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "also vary in" in p.stderr, p.stderr
    # A key zipped with x takes one value per x: no ambiguity, nothing to hold.
    grid_and_plot(bsg_hil, root, tmp_path, "z",
                  '[[axis]]\nzip = { "belt.stiffness_n_m" = [33264.0, 61776.0], "belt.damping_n_s_m" = [13.0, 7.0] }\n'
                  '[[axis]]\nkey = "ecu.tuning"\nvalues = ["stiff", "active-damping"]\n',
                  "start_vibration_nm")
    # --where compares numbers as numbers; a value no row has is said as such.
    p = subprocess.run([str(bsg_hil), "sweep", "plot", str(d), "--y", "t_750rpm_s", "--x", "ecu.loop_delay_s",
                        "--by", "ecu.tuning", "--where", "belt.stiffness_n_m=47520"], cwd=root, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    p = subprocess.run([str(bsg_hil), "sweep", "plot", str(d), "--y", "t_750rpm_s", "--x", "ecu.loop_delay_s",
                        "--by", "ecu.tuning", "--where", "belt.stiffness_n_m=1"], cwd=root, capture_output=True, text=True)
    assert p.returncode == 2 and "no row matches" in p.stderr, p.stderr


def test_a_campaign_shards_like_a_grid(bsg_hil, root, tmp_path):
    total = 0
    for i in (1, 2):
        p = subprocess.run([str(bsg_hil), "campaign", "config/engine-start.toml", "--count", "50", "--shard", f"{i}/2",
                            "--out", str(tmp_path / f"c{i}")], cwd=root, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stdout + p.stderr
        r = json.loads((tmp_path / f"c{i}" / "campaign.json").read_text())
        assert r["shard"] == f"{i}/2"
        total += r["scenarios"]
    assert total == 50
