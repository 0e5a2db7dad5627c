"""The CPU step under host contention: the small flows' column collapse (benchmarks/small_flows.py)
with 0, 1 or 2 busy processes beside it, at ``threads=None`` (wdem's default: all cores, with
the team giving way to one thread while that is far faster, :class:`wdem.simulation.threads.
ThreadTeam`), a fixed 2 and 1.

    python benchmarks/contention.py --loads 0 1 2 --rounds 2 --steps 10000 --cache /tmp/sf

Each busy process is a Python loop that spins on a core for the length of a load's runs.
Prints, per load and thread setting, wdem's step-loop wall time [s] for ``--steps`` steps (one
line per round); ``--json`` appends them as JSON lines.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def _spin() -> None:
    while True:  # (terminated when the load's runs end)
        pass


def step_time(threads: str, steps: int, cache: str) -> float:
    cmd = [sys.executable, os.path.join(HERE, "small_flows.py"), "--case", "collapse", "--wdem-only", "--steps",
           str(steps), "--cache", cache, "--repeat", "1"]
    if threads != "auto":
        cmd += ["--threads", threads]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    return float(json.loads(out[out.index("{"):])["wdem_step_s_median"])


def main(argv=None) -> list:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--loads", type=int, nargs="+", default=[0, 1, 2], help="busy processes beside wdem")
    ap.add_argument("--threads", nargs="+", default=["auto", "2", "1"], help="auto: threads=None")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--cache", default="/tmp/sf", help="small_flows.py's start-state cache folder")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = []
    for load in args.loads:
        busy = [mp.Process(target=_spin, daemon=True) for _ in range(load)]
        for p in busy:
            p.start()
        time.sleep(1.0)
        try:
            for rnd in range(args.rounds):
                for th in args.threads:
                    t = step_time(th, args.steps, args.cache)
                    row = {"load": load, "threads": th, "round": rnd, "steps": args.steps, "step_loop_s": t}
                    print(f"load {load} threads {th}: {t:.2f} s", flush=True)
                    rows.append(row)
                    if args.json:
                        with open(args.json, "a") as f:
                            f.write(json.dumps(row) + "\n")
        finally:
            for p in busy:
                p.terminate()
                p.join(timeout=5.0)
    return rows


if __name__ == "__main__":
    main()
