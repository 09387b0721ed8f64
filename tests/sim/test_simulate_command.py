"""``gcs-ptpf simulate`` through the dispatcher, as a user runs it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gcs_ptpf.cli import main
from gcs_ptpf.figures import FIGURE_NAMES
from gcs_ptpf.trajectory import Trajectory

ROOT = Path(__file__).resolve().parents[2]
FLIGHT = ROOT / "mission_configs" / "paper_flight.toml"


def test_single_run_writes_outputs_and_reports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["simulate", str(FLIGHT), "--out", str(out), "--duration", "3"]) == 0
    stdout = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["mission"] == "paper_flight"
    assert metrics["t_end"] == pytest.approx(3.0)
    traj = Trajectory.load_npz(out / "trajectory.npz")
    assert traj.t[-1] == pytest.approx(3.0) and traj.count == 6
    csv_rows = (out / "trajectory.csv").read_text().count("\n") - 1
    assert csv_rows == traj.t.size * traj.count
    for name in FIGURE_NAMES[:-1]:
        assert (out / f"{name}.png").read_bytes()[:4] == b"\x89PNG", name
    assert not (out / "ablation_errors.png").exists()
    assert not (out / "metrics_ablation.json").exists()
    # 3 s is shorter than the x settling time (~25 s): the run succeeded, the verdict did not
    assert metrics["verdict"]["settling_reached"] is False
    assert "verdict: FAIL" in stdout and "settling time reached" in stdout
    assert str(out / "trajectory.csv") in stdout
    rows = [line.split() for line in stdout.splitlines()]
    # one table row per vehicle: its number, then max|xi1| x y z as numbers
    assert [r[0] for r in rows if len(r) > 4 and r[0].isdigit() and r[1][0].isdigit()] == [
        str(n) for n in range(1, 7)]


def test_ablation_without_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "abl"
    argv = ["simulate", str(FLIGHT), "--out", str(out), "--duration", "2", "--ablation", "--no-figures",
            "--no-avoidance"]
    assert main(argv) == 0
    abl = json.loads((out / "metrics_ablation.json").read_text())
    main_m = json.loads((out / "metrics.json").read_text())
    assert abl["t_end"] == pytest.approx(2.0)
    assert abl["max_xi1"] != main_m["max_xi1"]  # a different envelope, so different xi
    assert main_m["avoidance_intervals"] == []  # --no-avoidance
    assert not list(out.glob("*.png"))
    assert "ablation (ρ = ρ0)" in capsys.readouterr().out


# 2 s ends before the settling times, so the batch summary's nan-reductions see all-NaN slices
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_monte_carlo(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "mc"
    argv = ["simulate", str(FLIGHT), "--out", str(out), "--seeds", "3", "--seed-base", "5",
            "--duration", "2"]
    assert main(argv) == 0
    mc = json.loads((out / "montecarlo.json").read_text())
    assert mc["seeds"] == 3 and mc["seed_base"] == 5 and mc["vehicles_per_seed"] == 6
    dist = mc["distribution"]["max_xi1"]
    assert 0 < dist["min"] <= dist["p50"] <= dist["max"]
    assert sorted(p.name for p in out.iterdir()) == ["montecarlo.json"]  # no record, no figures
    stdout = capsys.readouterr().out
    assert "3 seeds" in stdout and "max |ξ1|" in stdout


def test_default_out_dir_and_quiet(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", str(FLIGHT), "--duration", "1", "--no-figures", "--quiet"]) == 0
    assert (tmp_path / "out" / "paper_flight" / "metrics.json").exists()
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "verdict: FAIL" in captured.err  # a failed verdict is still reported under --quiet


def test_missing_mission_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "no_such_mission.toml"
    assert main(["simulate", str(missing), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "no_such_mission.toml" in err and "gcs-ptpf simulate: error" in err
    assert not (tmp_path / "o").exists()


def test_invalid_mission_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[mission\nname = 1\n")
    assert main(["simulate", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "bad.toml" in capsys.readouterr().err


def test_ablation_with_seeds_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", str(FLIGHT), "--seeds", "2", "--ablation", "--out", str(tmp_path)]) == 2
    assert "--ablation" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--duration", "-1"], ["--duration", "nan"], ["--seeds", "0"],
                                  ["--seed-base", "-3"]])
def test_bad_numbers_are_usage_errors(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["simulate", str(FLIGHT), *argv])
    assert exc.value.code == 2
    assert argv[0] in capsys.readouterr().err


def test_no_avoidance_changes_the_flight(tmp_path: Path) -> None:
    """--no-avoidance reaches the simulator: the tracks differ once a bird is near."""
    a, b = tmp_path / "a", tmp_path / "b"
    common = ["--duration", "7", "--no-figures", "--quiet"]
    assert main(["simulate", str(FLIGHT), "--out", str(a), *common]) == 0
    assert main(["simulate", str(FLIGHT), "--out", str(b), "--no-avoidance", *common]) == 0
    ta, tb = Trajectory.load_npz(a / "trajectory.npz"), Trajectory.load_npz(b / "trajectory.npz")
    assert ta.avoid_active.any() and not tb.avoid_active.any()
    assert not np.allclose(ta.P, tb.P)


def test_progress_bar_on_a_terminal() -> None:
    """The TTY path (not taken under pytest's capture): the bar renders simulated seconds."""
    import io

    from rich.console import Console

    from gcs_ptpf.sim.command import _progress

    buf = io.StringIO()
    console = Console(file=buf, force_terminal=True, width=100)
    with _progress(console, True) as track:
        update = track("paper_flight", 40.0)
        assert update is not None
        update(10.0, 40.0)
        update(40.0, 40.0)
    assert "40.0/40.0 s simulated" in buf.getvalue()
    with _progress(console, False) as track:
        assert track("x", 1.0) is None


def test_default_out_dir_name_is_safe() -> None:
    from gcs_ptpf.sim.command import _safe_name

    assert _safe_name("paper_flight") == "paper_flight"
    assert _safe_name("../../etc/x y") == "etc_x_y"
    assert _safe_name("..") == "mission"
