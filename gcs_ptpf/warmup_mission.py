"""A small built-in mission for compiling and smoke-testing the kernels (no file needed)."""

from __future__ import annotations

from gcs_ptpf.mission import Mission, parse_mission


def small_mission() -> Mission:
    """Three vehicles, a line reference, one bird, 50 Hz, saturated, lagged, on the ground."""
    return parse_mission({
        "mission": {"name": "warmup", "duration": 1.0},
        "reference": {"kind": "line", "start": [0.0, 0.0, 3.0], "velocity": [0.0, 1.0, 0.0]},
        "vehicles": {"count": 3, "a_max": 10.0, "lag": 0.05, "ground": True,
                     "positions": [[4.0, 0.0, 0.0], [8.0, 0.5, 0.0], [12.0, 1.0, 0.0]]},
        "formation": {"offset_step": [4.0, 0.0, 0.0], "velocity_offset": [0.0, 1.0, 0.0]},
        "topology": {"kind": "chain"},
        "envelope": {"position": {"rho0": [5.0, 5.0, 5.0], "rho_inf": [1.0, 1.0, 1.0], "l": 0.01},
                     "velocity": {"rho0": [6.0, 6.0, 6.0], "rho_inf": [3.0, 3.0, 3.0], "l": 0.01}},
        "controller": {"K1": [2.5, 2.5, 2.5], "K2": [8.0, 8.0, 8.0], "v_max": 2.5, "a_max": 10.0},
        "obstacles": [{"position": [8.0, 1.0, 1.0], "velocity": [0.0, 0.5, 0.5], "radius": 0.3}],
        "disturbance": {"kind": "paper"},
        "control": {"rate": 50.0},
        "simulation": {"delay_steps": 1},
    }, source="<warm-up mission>")
