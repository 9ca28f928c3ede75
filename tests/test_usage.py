"""agents/usage.py: the figures a vessel or the observer reports of itself."""

from __future__ import annotations

import subprocess
import sys

from flotilla.agents.usage import peak_rss_mb


def test_a_process_reports_its_own_peak_memory_not_its_parent_s() -> None:
    """A vessel started by a launcher much larger than itself reports its own peak (ru_maxrss,
    after fork and exec, still holds the parent's)."""
    held = bytearray(300 * 1024 * 1024)
    held[:: 4096] = b"\x01" * len(held[:: 4096])  # touched: resident
    assert peak_rss_mb() > 300
    code = "from flotilla.agents.usage import peak_rss_mb; print(peak_rss_mb())"
    child = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True, text=True, check=True, timeout=60,
    )
    assert 5 < float(child.stdout) < 100, child.stdout
    del held
