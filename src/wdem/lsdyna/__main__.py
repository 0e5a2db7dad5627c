"""``python -m wdem.lsdyna DECK --device cuda:0 --out out/``: run an LS-DYNA keyword deck."""

from __future__ import annotations

import argparse
import logging
import sys

from . import DeckError, run_deck


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m wdem.lsdyna", description="Run an LS-DYNA keyword deck with wdem: "
                                 "USD, VTK and d3plot frames at the *DATABASE_BINARY_D3PLOT interval (USD needs usd-core, "
                                 "VTK meshio, d3plot lasso-python: pip install \"wdem[lsdyna]\"; each is skipped "
                                 "with a warning when its package is missing).")
    ap.add_argument("deck", help="the keyword deck (.k, .key, .dyn)")
    ap.add_argument("--device", default="cpu", help="Warp device: cpu or cuda:0")
    ap.add_argument("--out", default="out", help="output folder")
    ap.add_argument("--end-time", type=float, default=None, help="override *CONTROL_TERMINATION ENDTIM [time]")
    ap.add_argument("--interval", type=float, default=None, help="override the *DATABASE_BINARY_D3PLOT DT [time]")
    ap.add_argument("--no-usd", action="store_true", help="skip the USD output")
    ap.add_argument("--no-vtk", action="store_true", help="skip the VTK output")
    ap.add_argument("--no-d3plot", action="store_true",
                    help="skip the d3plot output (OUT/DECK_d3plot/d3plot: sphere centres, velocities, times)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        sim = run_deck(args.deck, device=args.device, out=args.out, end_time=args.end_time,
                       output_interval=args.interval, usd=not args.no_usd, vtk=not args.no_vtk,
                       d3plot=not args.no_d3plot)
    except DeckError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.deck}: {sim.count} spheres, {sim.steps} steps of {sim.dt:.6g} to t = {sim.time:.6g}; "
          f"output in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
