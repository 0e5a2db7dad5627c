"""Read time of a large keyword deck: 1e6 *NODE lines and 1e6 *ELEMENT_DISCRETE_SPHERE lines.

    python benchmarks/deck_read.py [--n 1000000] [--free]

Writes the deck (fixed format, the standard widths; ``--free``: comma format) to a temporary
folder, then times ``wdem.lsdyna.read_deck`` (best of 3) and checks the spheres read back.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def write(path: str, n: int, free: bool) -> None:
    rng = np.random.default_rng(0)
    x = np.round(rng.uniform(-1.0, 1.0, (n, 3)), 6)
    r = np.round(rng.uniform(0.001, 0.002, n), 7)
    nid = np.arange(1, n + 1)
    with open(path, "w") as fh:
        fh.write("*KEYWORD\n*SECTION_SOLID\n         1\n*MAT_ELASTIC\n         1    2500.0     1.0e7       0.3\n"
                 "*PART\ngrains\n         1         1         1\n*NODE\n")
        if free:
            rows = (f"{i},{a!r},{b!r},{c!r}" for i, a, b, c in zip(nid.tolist(), *x.T.tolist()))
        else:
            rows = (f"{i:8d}{a:16.6f}{b:16.6f}{c:16.6f}" for i, a, b, c in zip(nid.tolist(), *x.T.tolist()))
        fh.write("\n".join(rows) + "\n*ELEMENT_DISCRETE_SPHERE\n")
        if free:
            rows = (f"{i},1,0.0,0.0,{q!r}" for i, q in zip(nid.tolist(), r.tolist()))
        else:
            rows = (f"{i:8d}{1:8d}{0.0:16.1f}{0.0:16.1f}{q:16.7f}" for i, q in zip(nid.tolist(), r.tolist()))
        fh.write("\n".join(rows) + "\n*END\n")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--free", action="store_true", help="comma (free) format instead of fixed width")
    args = ap.parse_args(argv)
    from wdem.lsdyna import read_deck

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "big.k")
        write(path, args.n, args.free)
        size = os.path.getsize(path) / 1e6
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            deck = read_deck(path)
            best = min(best, time.perf_counter() - t0)
        assert deck.scene.num_spheres == args.n
        print(f"{args.n} nodes + {args.n} spheres, {'free' if args.free else 'fixed'} format, {size:.0f} MB: "
              f"read_deck {best:.2f} s (best of 3)")


if __name__ == "__main__":
    main()
