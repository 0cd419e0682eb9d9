"""The random fault campaign offline (`bsg-hil campaign`), at the size the issue asks: 2000
scenarios without and 2000 with authenticated torque requests, every rejection, unknown ID and
timeout explained by a fault, every fault detected or undetected for a stated reason, no panic;
its runtime printed."""

import json
import subprocess

import pytest


@pytest.mark.parametrize("config", ["config/engine-start.toml", "config/engine-start-secoc.toml"])
def test_two_thousand_random_scenarios_all_accounted(bsg_hil, root, config):
    if "secoc" in config and not (root / "target" / "keys" / "bench.key").exists():
        subprocess.run([str(bsg_hil), "keygen", "target/keys/bench.key"], cwd=root, check=True)
    out = root / "target" / "campaign" / ("secoc" if "secoc" in config else "plain")
    p = subprocess.run([str(bsg_hil), "campaign", config, "--count", "2000", "--seed", "1", "--out", str(out)],
                       cwd=root, capture_output=True, text=True, timeout=1200)
    print("\n" + p.stdout)
    assert p.returncode == 0, p.stdout + p.stderr
    r = json.loads((out / "campaign.json").read_text())
    assert r["scenarios"] == 2000 and r["disagreements"] == []
    assert r["rejections"] > 10_000 and r["explained"] == r["rejections"]
    kinds = r["by_kind"]
    assert len(kinds) == 16, kinds
    # Kinds that break every frame they touch are always detected.
    for k in ("bad_crc", "dlc", "counter_jump", "random", "inject", "blackout"):
        assert kinds[k][3] == 0, (k, kinds[k])
    assert " scenarios in " in p.stdout and " s on " in p.stdout


def test_one_scenario_reproduces_from_its_seed(bsg_hil, root, tmp_path):
    """`--scenario-seed S` (what a disagreement prints) runs that one scenario again: its file
    on stdout and in the output directory, its account, exit 0 when it agrees. (That the
    account finds a silent loss or a missed rejection is tests/faults_offline.rs.)"""
    p = subprocess.run([str(bsg_hil), "campaign", "config/engine-start.toml", "--scenario-seed", "12345",
                        "--out", str(tmp_path)], cwd=root, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "[[fault]]" in p.stdout and '"unexplained": []' in p.stdout
    assert (tmp_path / "seed-12345.toml").read_text() in p.stdout + "\n"
