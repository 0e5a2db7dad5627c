"""``python -m wdem.lsdyna DECK --device cuda:0 --out out/``: run an LS-DYNA keyword deck."""

from __future__ import annotations

import argparse
import logging
import sys

from . import DeckError, run_deck


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m wdem.lsdyna", description="Run an LS-DYNA keyword deck with wdem: "
                                 "USD and VTK frames at the *DATABASE_BINARY_D3PLOT interval.")
    ap.add_argument("deck", help="the keyword deck (.k, .key, .dyn)")
    ap.add_argument("--device", default="cpu", help="Warp device: cpu or cuda:0")
    ap.add_argument("--out", default="out", help="output folder")
    ap.add_argument("--end-time", type=float, default=None, help="override *CONTROL_TERMINATION ENDTIM [time]")
    ap.add_argument("--interval", type=float, default=None, help="override the *DATABASE_BINARY_D3PLOT DT [time]")
    ap.add_argument("--no-usd", action="store_true", help="skip the USD output")
    ap.add_argument("--no-vtk", action="store_true", help="skip the VTK output")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        sim = run_deck(args.deck, device=args.device, out=args.out, end_time=args.end_time,
                       output_interval=args.interval, usd=not args.no_usd, vtk=not args.no_vtk)
    except DeckError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.deck}: {sim.count} spheres, {sim.steps} steps of {sim.dt:.6g} to t = {sim.time:.6g}; "
          f"output in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
