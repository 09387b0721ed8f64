"""Vehicle separation through the commands: metrics.json, the figure, the Monte Carlo summary,
``gcs-ptpf check`` (docs/separation.md)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs_ptpf.cli import main

CROSSING = """
[mission]
name = "crossing"
duration = {duration}

[reference]
kind = "line"
start = [0.0, 0.0, 3.0]
velocity = [0.0, 0.0, 0.0]

[vehicles]
count = 2
a_max = 10.0
lag = 0.05
{spawn}

[formation]
offsets = [[12.0, 0.0, 0.0], [0.0, 0.0, 0.0]]

[topology]
kind = "complete"
pinned = [1, 2]

[envelope.position]
rho0 = [16.0, 4.0, 4.0]
rho_inf = [1.0, 1.0, 1.0]
l = [0.01, 0.01, 0.01]
settling_time = [12.0, 12.0, 12.0]

[envelope.velocity]
rho0 = [4.5, 4.5, 4.5]
rho_inf = [3.0, 3.0, 3.0]
l = [0.01, 0.01, 0.01]
settling_time = [3.0, 3.0, 3.0]

[controller]
K1 = [2.5, 2.5, 2.5]
K2 = [8.0, 8.0, 8.0]
v_max = 2.5
a_max = 10.0

[avoidance]
vehicles = {vehicles}

[simulation]
delay_steps = 1
"""

FIXED = 'positions = [[0.0, 0.0, 3.0], [12.0, 0.0, 3.0]]'


def write(tmp_path: Path, vehicles: bool = True, spawn: str = FIXED, duration: float = 20.0) -> Path:
    p = tmp_path / f"crossing_{vehicles}.toml"
    p.write_text(CROSSING.format(vehicles=str(vehicles).lower(), spawn=spawn, duration=duration))
    return p


@pytest.mark.parametrize("vehicles", [True, False])
def test_simulate_reports_separation_and_the_verdict_counts_vehicle_collisions(
        tmp_path: Path, vehicles: bool, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    main(["simulate", str(write(tmp_path, vehicles)), "--out", str(out)])
    m = json.loads((out / "metrics.json").read_text())
    stdout = capsys.readouterr().out
    assert m["separation"] == 1.5 and m["vehicle_radius"] == 0.5
    assert m["min_separation_pair"] == [1, 2] and 0 < m["min_separation_t"] < 20
    assert "vehicle separation: min" in stdout
    assert (out / "vehicle_separation.png").read_bytes()[:4] == b"\x89PNG"
    if vehicles:
        assert m["min_separation"] >= 1.5 and m["vehicle_collisions"] == 0
        assert m["verdict"]["collision_free"] and "verdict: PASS" in stdout
    else:
        assert m["vehicle_collisions"] > 0 and m["separation_violations"] >= m["vehicle_collisions"]
        assert not m["verdict"]["collision_free"] and "verdict: FAIL" in stdout


def test_monte_carlo_summary_reports_separation(tmp_path: Path) -> None:
    spawn = 'spawn = { kind = "random", low = [0.0, -1.0, 3.0], high = [12.0, 1.0, 3.0], seed = 0 }'
    out = tmp_path / "mc"
    main(["simulate", str(write(tmp_path, spawn=spawn, duration=5.0)), "--seeds", "4",
          "--out", str(out), "--quiet"])
    s = json.loads((out / "montecarlo.json").read_text())
    d = s["distribution"]["min_separation"]
    assert 0 < d["min"] <= d["p50"] <= d["max"]
    assert 0 <= s["runs_with_separation_violations"] <= 4 and s["separation"] == 1.5
    assert {"separation_violations", "vehicle_collisions"} <= set(s)


def test_check_reports_predicted_separation_and_not_flyable_below_it(tmp_path: Path) -> None:
    fig = tmp_path / "sep.png"
    rc = main(["check", str(write(tmp_path, vehicles=False)), "--json", str(tmp_path / "c.json"),
               "--figure", str(fig)])
    rep = json.loads((tmp_path / "c.json").read_text())
    f = {x["name"]: x for x in rep["findings"]}
    assert not f["predicted separation"]["ok"] and f["predicted separation"]["min_separation"] < 1.5
    assert f["formation spacing"]["ok"]  # slots 12 m apart
    assert rc == 1 and rep["verdict"].startswith("not flyable")
    assert fig.read_bytes()[:4] == b"\x89PNG"
    main(["check", str(write(tmp_path, vehicles=True)), "--json", str(tmp_path / "d.json")])
    f = {x["name"]: x for x in json.loads((tmp_path / "d.json").read_text())["findings"]}
    assert f["predicted separation"]["ok"] and f["predicted separation"]["min_separation"] >= 1.5
