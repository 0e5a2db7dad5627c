"""Write the keyword decks of this folder from the Python examples' scenes (wdem.lsdyna.write_deck).

    python examples/decks/make_decks.py            # rewrites drop_test.k, hopper.k, bonded_beam.k

Each deck is the scene of its example (``make_scene`` in ``examples/<name>.py``) at the example's
default size, with the run's end time and output interval, so that

    python -m wdem.lsdyna examples/decks/hopper.k --device cuda:0 --out out/

runs what ``python examples/hopper.py`` runs (paper Figs. 2, 9 and 14).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from wdem.lsdyna import write_deck  # noqa: E402


def drop_test(out: Path, ndamp: float = 0.3, duration: float = 2.0) -> Path:
    import drop_test as ex

    scene, options = ex.make_scene(ndamp)
    return write_deck(scene, out / "drop_test.k", title=f"Paper Fig. 2: drop from 1 m onto a fixed sphere, NDAMP {ndamp}",
                      end_time=duration, output_interval=0.002, **options)


def hopper(out: Path, silo: float = 16.0, height: float = 48.0, settle: float = 0.45, duration: float = 2.5) -> Path:
    import hopper as ex

    scene, options = ex.make_scene(silo, 6.0, height, settle)
    return write_deck(scene, out / "hopper.k", title=f"Paper Fig. 9: silo discharge, plug opens at t = {settle} s",
                      end_time=settle + duration, output_interval=0.01, **options)


def bonded_beam(out: Path, n: int = 3) -> Path:
    import bonded_beam as ex

    scene, options = ex.make_scene(n)
    sim = scene.build(device="cpu", **options)  # the bulk density and the first bending mode, as the example
    x, d, n_len, span = ex.lattice(n)
    nb = len(x)
    rho_b = float(sim.masses()[:nb].sum() / sim.bonds.volumes()[:nb].sum())
    omega1 = (math.pi / span) ** 2 * math.sqrt(ex.E_MOD * ex.H**4 / 12.0 / (rho_b * ex.H * ex.H))
    t_run = 4.0 * 2.0 * math.pi / omega1
    return write_deck(scene, out / "bonded_beam.k", title=f"Paper Fig. 14: bonded beam on two supports, {n} x {n}",
                      end_time=t_run, output_interval=t_run / 20, global_damping=2.0 * omega1, **options)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(HERE))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for make in (drop_test, hopper, bonded_beam):
        print(f"wrote {make(out)}")


if __name__ == "__main__":
    main()
