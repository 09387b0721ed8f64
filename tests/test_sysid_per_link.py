"""System ids unique per link, not per swarm: past 255 vehicles they cycle; a mission of 300
parses, simulates and resolves one endpoint per vehicle; only a repeat on one link is refused."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs_ptpf.errors import MissionError
from gcs_ptpf.mavlink.endpoints import default_sysid, repeated_on_a_link
from gcs_ptpf.mission import parse_mission

CONFIGS = Path(__file__).resolve().parents[1] / "mission_configs"


@pytest.fixture(scope="module")
def paper_dict() -> dict[str, Any]:
    with open(CONFIGS / "paper.toml", "rb") as f:
        return tomllib.load(f)


def _big(paper_dict: dict[str, Any], n: int) -> dict[str, Any]:
    d = copy.deepcopy(paper_dict)
    d["vehicles"]["count"] = n
    d["vehicles"]["positions"] = [[4.0 * i, 0.0, 3.0] for i in range(1, n + 1)]  # on the slots
    d["vehicles"].pop("spawn", None)
    return d


def test_default_sysid_is_base_plus_index_then_cycles_through_1_to_255() -> None:
    got = [default_sysid(1, i) for i in (0, 1, 254, 255, 256, 299, 509, 510)]
    assert got == [1, 2, 255, 1, 2, 45, 255, 1]
    assert [default_sysid(10, i) for i in (0, 245, 246)] == [10, 255, 1]
    ids = [default_sysid(7, i) for i in range(1000)]
    assert min(ids) == 1 and max(ids) == 255
    assert all(len(set(ids[k:k + 255])) == 255 for k in range(0, 745))  # any 255 in a row distinct


def test_repeated_on_a_link_flags_only_one_links_repeats() -> None:
    assert repeated_on_a_link([1, 1, 1], [None, None, None]) == []  # own links: never shared
    assert repeated_on_a_link([1, 1], ["udpin:h:1", "udpin:h:2"]) == []  # two links
    assert repeated_on_a_link([1, 2, 1], ["tcp:h:5", "tcp:h:5", "tcp:h:5"]) == [("tcp:h:5", 1, [0, 2])]


def test_mission_of_300_parses_simulates_and_gets_one_endpoint_each(paper_dict: dict[str, Any]) -> None:
    from gcs_ptpf.live.command import resolve_endpoints
    from gcs_ptpf.sim.simulator import simulate

    m = parse_mission(_big(paper_dict, 300), source="m.toml")
    ids = m.vehicles.sysids
    assert ids[:255] == list(range(1, 256)) and ids[255:] == list(range(1, 46))
    res = simulate(m, duration=0.05, record=False)
    assert np.isfinite(res.metrics["max_xi1"])
    conns = resolve_endpoints(m, {})  # PX4 SITL scheme: a port per vehicle
    assert len(set(conns)) == 300
    assert conns[0] != conns[255] and ids[0] == ids[255]  # same id, different links: fine


def test_a_system_id_repeated_on_one_endpoint_is_refused(paper_dict: dict[str, Any]) -> None:
    from gcs_ptpf.live.command import resolve_endpoints

    d = _big(paper_dict, 3)
    d["vehicle"] = [{"number": 1, "sysid": 9, "endpoint": "tcp:127.0.0.1:5760"},
                    {"number": 3, "sysid": 9, "endpoint": "tcp:127.0.0.1:5760"}]
    with pytest.raises(MissionError, match=r"vehicles 1, 3 share endpoint 'tcp:127.0.0.1:5760' and "
                                           r"system id 9: ids must be unique per link"):
        parse_mission(d, source="m.toml")
    d["vehicle"][1]["endpoint"] = "tcp:127.0.0.1:5761"  # control: the same id on another link
    m = parse_mission(d, source="m.toml")
    assert m.vehicles.sysids == [9, 2, 9]
    # the flags can put two vehicles on one link too: refused before anything opens
    with pytest.raises(ValueError, match=r"^vehicles 1, 3 share endpoint 'tcp:127.0.0.1:5760'"):
        resolve_endpoints(m, {3: "tcp:127.0.0.1:5760"})


def test_replay_refuses_a_log_whose_ids_repeat(paper_dict: dict[str, Any]) -> None:
    from gcs_ptpf.replay import replay

    m = parse_mission(_big(paper_dict, 300), source="m.toml")
    with pytest.raises(MissionError, match="system ids repeat across links"):
        replay(None, m)  # type: ignore[arg-type]  # refused before the log is read
