"""Two builds or settings compared on a noisy shared machine: both commands run *at the same
time*, each on one thread pinned to its own core, the cores swapped from pair to pair, and
the ratio taken within each pair. Both see the same stretch of the host's load (its steal and
its share of cache and memory), which moves a timing run one after the other by up to 2x
within minutes here (docs/benchmarks.md); within a pair it cancels. What it cannot measure:
two-thread scaling (each command has one core).

    python benchmarks/ab_pinned.py --a "CMD A" --b "CMD B" [--pairs 6] [--key s_per_step]

Each command must print its figure last: a number on its last line, or a JSON object whose
``--key`` field holds it (smaller is better: a time). Prints each pair's figures, the ratio
B / A, the machine's steal share over the pair (`machine_load`) and the median ratio; writes
nothing. Linux only (`taskset`)."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine_load import CpuShares  # noqa: E402


def figure(out: str, key: str) -> float:
    """The figure a command printed last: a bare number, or ``key`` of a JSON object."""
    last = out.strip().splitlines()[-1].strip()
    try:
        return float(last)
    except ValueError:
        return float(json.loads(last)[key])


def pair(a: str, b: str, cpu_a: int, cpu_b: int, key: str) -> tuple[float, float, float]:
    env = dict(os.environ, RAYON_NUM_THREADS="1")
    # each command's output into a file of its own: a pipe read only after the other command
    # ends could fill and stall the second command, which would then be timed waiting
    with tempfile.TemporaryFile("w+") as fa, tempfile.TemporaryFile("w+") as fb:
        with CpuShares() as load:
            pa = subprocess.Popen(["taskset", "-c", str(cpu_a), "bash", "-c", a], stdout=fa, text=True, env=env)
            pb = subprocess.Popen(["taskset", "-c", str(cpu_b), "bash", "-c", b], stdout=fb, text=True, env=env)
            pa.wait()
            pb.wait()
        if pa.returncode or pb.returncode:
            raise RuntimeError(f"a command failed (A rc {pa.returncode}, B rc {pb.returncode})")
        fa.seek(0)
        fb.seek(0)
        return figure(fa.read(), key), figure(fb.read(), key), load.shares.get("steal", float("nan"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--a", required=True, help="the reference command")
    ap.add_argument("--b", required=True, help="the command compared with it")
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--key", default="s_per_step", help="the JSON field holding the figure")
    ap.add_argument("--cpus", default="0,1", help="the two cores to pin to")
    a = ap.parse_args()
    if a.pairs < 1:
        raise SystemExit(f"invalid --pairs = {a.pairs}: at least 1")
    c = [int(v) for v in a.cpus.split(",")]
    if len(c) != 2 or c[0] == c[1] or min(c) < 0 or max(c) >= (os.cpu_count() or 1):
        raise SystemExit(f"invalid --cpus = {a.cpus}: two different cores of the {os.cpu_count()} here")
    ratios = []
    for k in range(a.pairs):
        ca, cb = (c[0], c[1]) if k % 2 == 0 else (c[1], c[0])
        fa, fb, steal = pair(a.a, a.b, ca, cb, a.key)
        ratios.append(fb / fa)
        print(f"pair {k + 1}: A {fa:.4g} (core {ca})  B {fb:.4g} (core {cb})  B/A {fb / fa:.3f}  steal {steal:.0f} %", flush=True)
    print(f"median B/A over {len(ratios)} pairs: {statistics.median(ratios):.3f} "
          f"(range {min(ratios):.3f}-{max(ratios):.3f})")


if __name__ == "__main__":
    main()
