"""The benchmarks' record of the machine's load (`benchmarks/machine_load.py`): the steal share
that says whether a timing was taken on a disturbed virtual machine."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from machine_load import CpuShares, read_counters, shares  # noqa: E402

STAT_A = "cpu  100 0 50 800 0 0 0 50 0 0\ncpu0 50 0 25 400 0 0 0 25 0 0\nintr 1 2 3\n"
STAT_B = "cpu  400 0 80 1100 10 0 0 410 0 0\ncpu0 200 0 40 550 5 0 0 205 0 0\nintr 1 2 3\n"


def test_shares_are_each_fields_part_of_the_ticks_between_two_readings():
    a, b = read_counters(STAT_A), read_counters(STAT_B)
    assert a == [100, 0, 50, 800, 0, 0, 0, 50] and b == [400, 0, 80, 1100, 10, 0, 0, 410]
    s = shares(a, b)
    # deltas 300 user, 30 system, 300 idle, 10 iowait, 360 steal of 1000 ticks: exact shares
    assert s == {"user": 30.0, "nice": 0.0, "system": 3.0, "idle": 30.0, "iowait": 1.0, "irq": 0.0,
                 "softirq": 0.0, "steal": 36.0}
    assert abs(sum(s.values()) - 100.0) < 1e-9


def test_no_reading_or_no_tick_gives_no_shares():
    a = read_counters(STAT_A)
    assert shares(None, a) == {} and shares(a, None) == {} and shares(a, a) == {}
    assert read_counters("intr 1 2 3\n") is None


def test_the_context_manager_reads_this_machine():
    with CpuShares() as load:
        sum(i * i for i in range(200_000))
    if Path("/proc/stat").exists():
        # a busy interval of a few milliseconds may see no tick; where it does, the shares sum to 100
        assert load.shares == {} or abs(sum(load.shares.values()) - 100.0) < 0.5
    else:
        assert load.shares == {}
