"""Side-by-side benchmarks of ferrox and its peers, in one run (docs/benchmarks.md).

Installs the peers into their own virtual environment (benchmarks/.envs/peers), then runs
each case in a fresh process per implementation with several repeats, and writes
benchmarks/results/latest.{json,md}. Ratios are peer median / ferrox median.

    python benchmarks/run_all.py [--repeats 5] [--cases soft_iron_10,...]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import subprocess
import sys
import venv
from pathlib import Path

HERE = Path(__file__).resolve().parent
PEER_ENV = HERE / ".envs" / "peers"
PEERS = ["magpylib==6.3.0", "magpylib-material-response==0.6.0"]
# (case, peers that implement it)
PLAN = [
    ("field_1e6_Jz", ["magpylib"]),
    ("field_1e6_Jxyz", ["magpylib"]),
    ("soft_iron_10_direct", ["mmr"]),
    ("soft_iron_10", ["mmr"]),
    ("soft_iron_20", ["mmr"]),
    ("soft_iron_30", ["mmr"]),
    ("soft_iron_40", ["mmr"]),
]
# fewer repeats where one run takes a minute
REPEATS_CAP = {"soft_iron_30": 3, "soft_iron_40": 3}


def peer_python() -> str:
    py = PEER_ENV / "bin" / "python"
    if not py.exists():
        venv.create(PEER_ENV, with_pip=True)
    subprocess.run([str(py), "-m", "pip", "install", "-q", *PEERS], check=True)
    return str(py)


def magtense_status(py: str) -> str:
    """MagTense is a listed peer; record whether it installs and imports here."""
    r = subprocess.run([py, "-m", "pip", "install", "-q", "magtense"], capture_output=True, text=True)
    if r.returncode != 0:
        return "does not install: " + r.stderr.strip().splitlines()[-1][:200]
    r = subprocess.run([py, "-c", "import magtense.magstatics"], capture_output=True, text=True)
    if r.returncode != 0:
        return "installs but does not import: " + r.stderr.strip().splitlines()[-1][:200]
    return "imports"


def run(py: str, impl: str, case: str, repeats: int) -> dict:
    env = dict(os.environ, PYTHONPATH="")
    r = subprocess.run([py, str(HERE / "runner.py"), "--impl", impl, "--case", case, "--repeats", str(repeats)],
                       capture_output=True, text=True, env=env)
    if r.returncode != 0:
        return {"impl": impl, "case": case, "error": r.stderr.strip().splitlines()[-1] if r.stderr else "failed"}
    return json.loads(r.stdout.strip().splitlines()[-1])


def _answer(a: dict) -> str:
    if "sum_abs_B_T" in a:
        return f"sum abs(B) = {a['sum_abs_B_T']:.12g} T"
    txt = f"B_z(gap) = {a['B_gap_T'][0][2]:.10f} T, mean J_z = {a['mean_Jz_T']:.10f} T, F_z = {a['Fz_N']:.9f} N"
    if "iterations" in a:
        txt += f" ({a['method']}, {a['iterations']} it.)"
    else:
        txt += f" ({a['method']})"
    return txt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cases", default="")
    a = ap.parse_args()
    wanted = set(filter(None, a.cases.split(",")))
    py_peer = peer_python()
    mt = magtense_status(py_peer)
    rows = []
    for case, peers in PLAN:
        if wanted and case not in wanted:
            continue
        reps = min(a.repeats, REPEATS_CAP.get(case, a.repeats))
        ours = run(sys.executable, "ferrox", case, reps)
        rows.append(ours)
        for p in peers:
            theirs = run(py_peer, p, case, reps)
            if "median_s" in theirs and "median_s" in ours:
                theirs["ratio_peer_over_ferrox"] = theirs["median_s"] / ours["median_s"]
            rows.append(theirs)
        print(json.dumps(rows[-1 - len(peers):]), flush=True)
    meta = {"date": dt.date.today().isoformat(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "python": platform.python_version(), "repeats": a.repeats, "magtense": mt, "peers": PEERS}
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "latest.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    lines = [f"Run {meta['date']} on {meta['machine']}, median of {a.repeats} (3 for 30^3 and 40^3); MagTense: {mt}", "",
             "| case | implementation | median [s] | peer / ferrox | peak RSS [MiB] | answer |", "|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['case']} | {r['impl']} | failed: {r['error']} | | | |")
            continue
        ratio = f"{r['ratio_peer_over_ferrox']:.1f}x" if "ratio_peer_over_ferrox" in r else ""
        lines.append(f"| {r['case']} | {r['impl']} | {r['median_s']:.3f} | {ratio} | {r['peak_rss_MiB']:.0f} | {_answer(r['answer'])} |")
    (HERE / "results" / "latest.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
