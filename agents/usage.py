"""What this process has used so far: its peak memory and each thread's CPU, from /proc.

A leaf of the standard library alone, shared by the vessel processes, the observer and the
benchmarks that report on them.
"""

from __future__ import annotations

import os
import resource
from pathlib import Path


def peak_rss_mb() -> float:
    """This process's peak resident memory since it started, MB: the kernel's high-water mark
    of its own address space (VmHWM). ru_maxrss would not do: after fork and exec it still
    holds the parent's peak at the fork, so every vessel reported its launcher's."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:  # not Linux
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def thread_cpu() -> dict[str, float]:
    """CPU seconds of each of this process's threads, by name (Zenoh's are named by pool)."""
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    try:
        for tid in os.listdir("/proc/self/task"):
            stat = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
            name = Path(f"/proc/self/task/{tid}/comm").read_text().strip()
            out[name] = out.get(name, 0.0) + (int(stat[11]) + int(stat[12])) / tick
    except OSError:  # not Linux: no such breakdown
        return {}
    return out
