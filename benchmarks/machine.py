"""What the benchmarks say about the machine they ran on, and the number formats their pages share
(imported by the scripts beside it)."""

from __future__ import annotations

import platform
from collections.abc import Mapping
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (or the platform's processor string)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info(threads: object) -> dict[str, object]:
    """The machine block every benchmark JSON carries: CPU, cores, load, platform, torch, threads."""
    import os

    import torch

    return {
        "cpu": cpu_model(),
        "logical_cpus": os.cpu_count(),
        "loadavg": list(os.getloadavg()),
        "platform": platform.platform(),
        "torch": torch.__version__,
        "threads": threads,
    }


def cpu_times() -> list[int] | None:
    """The machine's cumulative CPU times from ``/proc/stat`` (clock ticks: user, nice, system, idle,
    iowait, irq, softirq, steal, ...), or None where there is no ``/proc/stat``."""
    try:
        return [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except (OSError, ValueError, IndexError):
        return None


def steal_fraction(before: list[int] | None, after: list[int] | None) -> float | None:
    """The share of the CPUs' time between two :func:`cpu_times` that the hypervisor gave to other
    machines ("steal"), or None if either is missing."""
    if before is None or after is None or len(before) < 8 or len(after) < 8:
        return None
    total = sum(after[:8]) - sum(before[:8])
    return (after[7] - before[7]) / total if total > 0 else None


def machine_line(machine: Mapping[str, object] | str) -> str:
    """One line for a results page from a :func:`machine_info` block: ``<cpu>, <n> logical CPUs,
    torch <version>`` (a string, as older result files recorded the machine, is returned as it is)."""
    if isinstance(machine, str):
        return machine
    return f"{machine['cpu']}, {machine['logical_cpus']} logical CPUs, torch {machine['torch']}"


def pct(x: float | None) -> str:
    """A fraction as a whole percentage for a results table (``0.853`` -> ``"85"``; None -> ``"-"``)."""
    return "-" if x is None else f"{100 * x:.0f}"
