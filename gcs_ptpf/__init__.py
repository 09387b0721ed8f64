"""gcs-ptpf: a ground-control bridge that flies a multirotor swarm in formation.

The control law is Huang et al. (2022), "Performance-guaranteed distributed control for
multiple plant protection UAVs with collision avoidance and a directed topology", made to hold
on a sampled, saturated loop. The math lives in :mod:`gcs_ptpf.core` (pure numpy, no I/O); the
drivers (simulate, live over MAVLink, replay of .tlog files) call the same core.
"""

__version__ = "0.1.0"
