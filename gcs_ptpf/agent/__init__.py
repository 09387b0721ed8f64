"""Distributed mode: one process per vehicle, the paper's per-agent law, messages over zenoh.

``gcs-ptpf agent`` flies one vehicle (:mod:`gcs_ptpf.agent.command`) with the central live
loop's machinery (:class:`~gcs_ptpf.live.runner.LiveRunner`: link, handshake, supervision, tlog,
setpoint shaping) and a law stepper that exchanges filter and state messages with the other
agents (:mod:`gcs_ptpf.agent.stepper`); ``gcs-ptpf swarm`` starts one agent per vehicle on this
machine and merges their records into one report (:mod:`gcs_ptpf.agent.swarm`). docs/distributed.md
explains the design.
"""
