"""Where and with what a run was made: the code's version and the machine (results' meta)."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
from pathlib import Path

__all__ = ["REPO", "code_version", "load_average", "machine_info", "now"]

REPO = Path(__file__).resolve().parents[2]
"""The checkout this package runs from (tools/experiment/ -> the repository root)."""


def now() -> str:
    """The local time, ISO 8601 with its offset, to the second."""
    return _dt.datetime.now().astimezone().isoformat(timespec="seconds")


def code_version(repo: Path = REPO) -> str:
    """The checkout's commit (read-only git), with "+changes" when .py files differ from it."""
    try:
        head = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, timeout=10,
                              check=False).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--", "*.py"],
                               capture_output=True, text=True, timeout=30,
                               check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head or "unknown") + ("+changes" if dirty else "")


def load_average() -> float:
    """The 1-minute load average (the timings depend on what else runs)."""
    return round(os.getloadavg()[0], 2)


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def machine_info() -> dict:
    """Node, platform, CPU, code version, cores, Python and the load at the start."""
    return {"node": platform.node(), "platform": platform.platform(), "cpu": _cpu_name(),
            "code": code_version(), "cores": os.cpu_count(),
            "python": platform.python_version(), "load_start": load_average()}
