"""No silent minutes: the kernel warm-up and the live loop's start-up say what they are doing."""

from __future__ import annotations

import logging
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

import gcs_ptpf.core.warmup as warmup
from gcs_ptpf.cli import main

ROOT = Path(__file__).resolve().parents[1]
PAPER_FLIGHT = ROOT / "mission_configs" / "paper_flight.toml"


def test_warmup_prints_a_line_per_kernel_group_and_a_heartbeat(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    def fake(progress: Callable[[int, str], None] | None = None) -> float:
        assert progress is not None
        for k, name in enumerate(warmup.GROUPS):
            progress(k, name)
            if k == 0:
                time.sleep(0.25)  # a long group: the heartbeat speaks meanwhile
        return 0.3

    monkeypatch.setattr(warmup, "ENABLED", True)
    monkeypatch.setattr(warmup, "warm_up", fake)
    monkeypatch.setattr(warmup, "HEARTBEAT_S", 0.05)
    warmup._main()
    out = capsys.readouterr().out
    assert out.startswith("compiling the numba kernels once")
    for k, name in enumerate(warmup.GROUPS):
        assert f"[{k + 1}/{len(warmup.GROUPS)}] {name}" in out
    assert "still compiling" in out
    assert "done: compiled the kernels in 0.3 s" in out


def test_warmup_without_numba_says_so(monkeypatch: pytest.MonkeyPatch,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(warmup, "ENABLED", False)
    warmup._main()
    assert "nothing to compile" in capsys.readouterr().out


def _free_udp_ports(n: int) -> list[int]:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


@pytest.fixture
def restore_logging() -> Iterator[None]:
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    prog = logging.getLogger("gcs_ptpf.live.progress")
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
    prog.setLevel(logging.NOTSET)


@pytest.mark.network
def test_run_says_per_vehicle_what_it_waits_for(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str],
                                                restore_logging: None) -> None:
    import gcs_ptpf.live.command as live
    import gcs_ptpf.live.runner as runner

    mission = tmp_path / "m.toml"
    mission.write_text(PAPER_FLIGHT.read_text(encoding="utf-8") + "heartbeat_timeout = 1.0\n",
                       encoding="utf-8")  # [flight] is the file's last table
    monkeypatch.setattr(live, "preflight", lambda *_a, **_k: [])  # not the design check here
    monkeypatch.setattr(runner, "PROGRESS_EVERY", 0.3)
    ports = _free_udp_ports(6)
    argv = ["run", str(mission), "--out", str(tmp_path / "o"), "--status", "none", "--no-figures"]
    argv += [f"--endpoint={i + 1}=udpin:127.0.0.1:{p}" for i, p in enumerate(ports)]
    assert main(argv) == 2  # nobody answers: refused, nothing armed
    err = capsys.readouterr().err
    assert "connecting to 6 vehicle(s): waiting for a heartbeat from each" in err, err
    for i, p in enumerate(ports):
        assert f"vehicle {i + 1}: waiting for a heartbeat (system {i + 1} on udpin:127.0.0.1:{p})" in err
    assert err.strip().splitlines()[-1].startswith("gcs-ptpf run: error: no heartbeat after 1 s")
