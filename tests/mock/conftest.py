"""Fixtures for the mock-vehicle tests: swarms on free loopback ports, always closed."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest

from sitl_mock import MockSwarm


@pytest.fixture
def make_swarm() -> Iterator[Callable[..., MockSwarm]]:
    """Build swarms (free ports); every one is stopped at the end of the test."""
    made: list[MockSwarm] = []

    def factory(count: int = 1, **kwargs: Any) -> MockSwarm:
        # These tests judge the protocol and state machine against exact kinematics (a pure
        # double integrator): the ``ideal`` response unless a test asks for another.
        kwargs.setdefault("response", "ideal")
        s = MockSwarm(count, **kwargs)
        made.append(s)
        return s

    yield factory
    for s in made:
        s.stop()
