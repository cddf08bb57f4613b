"""What the machine's CPUs did while a benchmark ran: the shares of user, system, idle and
*steal* time over an interval, from the kernel's /proc/stat counters (all CPUs together).

Steal is the time the hypervisor ran something else on a virtual CPU that had work: on a
shared virtual machine it is the part of the noise a benchmark can see. On the development
machine (2 virtual cores) the 0.5 mm dome step took 3.8-4.5 s with 18-20 % steal, against
1.2-1.3 s on quiet stretches (docs/benchmarks.md), so a timing is worth reading only with the
steal beside it. Linux only; elsewhere the shares are empty.

    with CpuShares() as load:
        work()
    load.shares  # {"user": 49.4, "system": 14.9, "idle": 17.2, "steal": 18.5, ...} [%]
"""

from __future__ import annotations

from pathlib import Path

FIELDS = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")


def read_counters(text: str | None = None) -> list[int] | None:
    """The first eight counters of the aggregate ``cpu`` line of /proc/stat (clock ticks), or
    None where there is no such file."""
    if text is None:
        p = Path("/proc/stat")
        if not p.exists():
            return None
        text = p.read_text()
    for line in text.splitlines():
        f = line.split()
        if f and f[0] == "cpu":
            vals = [int(v) for v in f[1:9]]
            return vals + [0] * (8 - len(vals))
    return None


def shares(before: list[int] | None, after: list[int] | None) -> dict[str, float]:
    """Each field's share [%] of the ticks between two readings (empty when either is missing
    or no tick passed)."""
    if before is None or after is None:
        return {}
    d = [b - a for a, b in zip(before, after)]
    total = sum(d)
    if total <= 0:
        return {}
    return {name: round(100.0 * v / total, 1) for name, v in zip(FIELDS, d)}


class CpuShares:
    """Context manager: ``.shares`` holds the interval's shares [%] once it exits."""

    def __enter__(self):
        self.shares: dict[str, float] = {}
        self._before = read_counters()
        return self

    def __exit__(self, *exc):
        self.shares = shares(self._before, read_counters())
        return False
