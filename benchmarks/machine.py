"""The machine a benchmark ran on, for its report (CPU model, cores, Python)."""

from __future__ import annotations

import os
import platform
import subprocess


def machine() -> str:
    """``'<CPU model>, <n> cores, Python <version>'`` (lscpu's model name where available)."""
    model = platform.processor() or platform.machine() or "?"
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}"
