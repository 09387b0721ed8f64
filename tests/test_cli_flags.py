"""Every bad command-line value is one line naming the flag and the rule, exit 2, no traceback."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs_ptpf.cli import main
from gcs_ptpf.mavlink.endpoints import endpoint_problem

ROOT = Path(__file__).resolve().parents[1]
MISSION = str(ROOT / "mission_configs" / "paper_flight.toml")
LOG = "flight.tlog"  # never opened: the flags are refused first

BAD = [
    # (argv, the flag the message must name)
    (["check", MISSION, "--rate", "0"], "--rate"),
    (["check", MISSION, "--rate", "-5"], "--rate"),
    (["check", MISSION, "--rate", "nan"], "--rate"),
    (["check", MISSION, "--delay", "-3"], "--delay"),
    (["check", MISSION, "--lag", "-1"], "--lag"),
    (["check", MISSION, "--a-max", "-10"], "--a-max"),
    (["check", MISSION, "--a-max", "0"], "--a-max"),
    (["tune", MISSION, "--a-max", "0"], "--a-max"),
    (["tune", MISSION, "--rate", "-1"], "--rate"),
    (["tune", MISSION, "--lag", "-0.1"], "--lag"),
    (["tune", MISSION, "--delay", "x"], "--delay"),
    (["simulate", MISSION, "--duration", "0"], "--duration"),
    (["simulate", MISSION, "--seeds", "0"], "--seeds"),
    (["simulate", MISSION, "--seed-base", "-1"], "--seed-base"),
    (["run", MISSION, "--speedup", "0"], "--speedup"),
    (["run", MISSION, "--speedup", "inf"], "--speedup"),
    (["run", MISSION, "--duration", "-5"], "--duration"),
    (["demo", "--speedup", "-1"], "--speedup"),
    (["demo", "--duration", "0"], "--duration"),
    (["replay", LOG, "--origin", "47", "8", "nan"], "--origin"),
    (["playback", LOG, "--speed", "0"], "--speed"),
    (["playback", LOG, "--base-send-port", "70000"], "--base-send-port"),
    (["playback", LOG, "--base-listen-port", "-1"], "--base-listen-port"),
    (["playback", LOG, "--systems", "1,300"], "--systems"),
    (["playback", LOG, "--start", "-2"], "--start"),
    (["playback", LOG, "--end", "0"], "--end"),
    (["identify", LOG, "--vehicle", "0"], "--vehicle"),
]


def _run(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's error path
        return int(exc.code or 0)


@pytest.mark.parametrize(("argv", "flag"), BAD, ids=[" ".join(a[:1] + a[2:]) for a, _ in BAD])
def test_bad_numeric_flag_is_one_line_exit_2(argv: list[str], flag: str,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert flag in last and "error" in last


@pytest.mark.parametrize("command", ["check", "simulate", "run", "demo"])
@pytest.mark.parametrize("content", [b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe", b"name = '\xe9t\xe9'\n"])
def test_binary_or_non_utf8_mission_is_one_line(command: str, content: bytes, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "mission.toml"
    bad.write_bytes(content)
    argv = [command, "--mission", str(bad)] if command == "demo" else [command, str(bad)]
    assert _run(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert "mission.toml: not a mission file" in err and "UTF-8" in err


def test_no_arguments_prints_usage_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run([]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: gcs-ptpf")
    assert "a command is required" in err


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    from importlib.metadata import version

    assert _run(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"gcs-ptpf {version('gcs-ptpf')}"


# --- item 1: connection strings ---------------------------------------------------------------

@pytest.mark.parametrize("conn", ["udpin:0.0.0.0:14540", "udpout:10.0.0.2:14550", "tcp:127.0.0.1:5760",
                                  "/dev/ttyUSB0,57600", "/dev/ttyACM0", "COM3", "COM4,115200"])
def test_accepted_endpoints(conn: str) -> None:
    assert endpoint_problem(conn) is None


@pytest.mark.parametrize("conn", ["garbage", "udpin:0.0.0.0", "tcp:host:99999", "udp::14540",
                                  "/dev/ttyUSB0,fast", "COM", "http://x:80"])
def test_refused_endpoints(conn: str) -> None:
    assert endpoint_problem(conn) is not None


def test_serial_module_is_installed() -> None:
    import serial  # noqa: F401  (pyserial: a dependency, so /dev/ttyUSB0,57600 can be opened)


def test_bad_endpoint_flag_refused_before_any_socket(capsys: pytest.CaptureFixture[str],
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    import gcs_ptpf.live.command as live

    def no_preflight(*_a: object, **_k: object) -> None:
        raise AssertionError("reached the design check / sockets with a bad endpoint")

    monkeypatch.setattr(live, "preflight", no_preflight)
    monkeypatch.setattr(live, "open_links", no_preflight)
    assert _run(["run", MISSION, "--endpoint", "1=garbage"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "serial" not in err
    line = err.strip().splitlines()[-1]
    assert "--endpoint '1=garbage'" in line
    for form in ("udpin:HOST:PORT", "udpout:HOST:PORT", "tcp:HOST:PORT", "/dev/ttyX[,BAUD]", "COMn"):
        assert form in line
