"""Aggregate particle-steps per second of a :class:`wdem.Batch` of K variants of a ~1e4-sphere
settled bed, against one such scene alone and against the K variants run one after another.

    python benchmarks/batch_throughput.py --device cuda:0 --variants 100 --json out/batch.jsonl
    python benchmarks/batch_throughput.py --device cpu --variants 8 --repeat 5

The bed (``bed.py``, SIDE^3 spheres, default side 22: 10,648) settles once (not timed); every
variant starts from that state with its own sliding friction (0.3 to 0.7: the same kernels, as a
calibration generation). Timed, after a warm-up that captures the step graphs:

- ``single``: one variant alone, ``sim.step(steps)``;
- ``batch``: all K variants as one batch, ``batch.step(steps)`` (CUDA: each variant's graph on
  its own stream, concurrently);
- ``sequential``: the same K simulations stepped one after another, ``sim.step(steps)`` each.

``--repeat`` rounds alternate batch and sequential (same process, same simulations; the order
swaps every round), and the medians are reported: the median over rounds of the ratio
``batch / sequential`` of wall times is the CPU figure of merit (a batch no slower per variant
than K single runs). Rates count every sphere
slot of every variant per step.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

import wdem  # noqa: E402

from bed import bed_scene, settled_bed_cached  # noqa: E402


def _sync(device) -> None:
    if wp.get_device(device).is_cuda:
        wp.synchronize_device(device)


def _timed(fn, device) -> float:
    _sync(device)
    t0 = time.perf_counter()
    fn()
    _sync(device)
    return time.perf_counter() - t0


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--variants", type=int, default=8, help="K, the variants of the batch")
    ap.add_argument("--side", type=int, default=22, help="SIDE^3 spheres per variant")
    ap.add_argument("--steps", type=int, default=None, help="timed steps per round (default 1000 CUDA, 200 CPU)")
    ap.add_argument("--repeat", type=int, default=3, help="alternating rounds of batch and sequential")
    ap.add_argument("--settle", type=float, default=None, help="settling time of the bed [s] (default 0.4 SIDE/30)")
    ap.add_argument("--cache", default=None, help=".npz cache of the settled bed")
    ap.add_argument("--json", default=None, help="append the result as one JSON line to this file")
    ap.add_argument("--funnel", action="store_true",
                    help="instead: the funnel study's five presets (examples/funnel_study.py, each its own step), "
                         "batch.run against the five single runs, alternating rounds of 4 x 17.5 ms")
    args = ap.parse_args(argv)
    if args.funnel:
        return funnel(args)
    dev = wp.get_device(args.device)
    steps = args.steps or (1000 if dev.is_cuda else 200)
    k_var = int(args.variants)
    if k_var < 1:
        raise SystemExit("--variants must be >= 1")
    settle = args.settle if args.settle is not None else 0.4 * args.side / 30.0
    x, rad, box, v, w = settled_bed_cached(args.side, args.device, settle, 0.0, args.cache)
    frictions = np.linspace(0.3, 0.7, k_var) if k_var > 1 else np.array([0.5])
    scenes = [bed_scene(x, rad, box, velocities=v, angular_velocities=w, fric=float(f)) for f in frictions]

    # one scene alone
    single = scenes[0].build(device=args.device, dt=1e-4)
    single.step(2 * single.graph_steps + 2)  # capture and warm up
    t_single = statistics.median(_timed(lambda: single.step(steps), args.device) for _ in range(args.repeat))
    n = single.n
    del single

    t0 = time.perf_counter()
    batch = wdem.Batch(scenes).build(device=args.device, dt=1e-4)
    t_build = time.perf_counter() - t0
    batch.step(2 * batch.sim(0).graph_steps + 2)
    t_batch, t_seq = [], []
    for r in range(args.repeat):  # alternating, the order swapped every round (a drifting machine)
        one = lambda: t_batch.append(_timed(lambda: batch.step(steps), args.device))  # noqa: E731
        other = lambda: t_seq.append(_timed(lambda: [s.step(steps) for s in batch.simulations], args.device))  # noqa: E731
        for fn in ((one, other) if r % 2 == 0 else (other, one)):
            fn()
    tb, ts = statistics.median(t_batch), statistics.median(t_seq)
    ratio = statistics.median(b / q for b, q in zip(t_batch, t_seq))
    res = {
        "device": str(dev), "device_name": getattr(dev, "name", str(dev)), "variants": k_var, "n_per_variant": n,
        "steps": steps, "repeat": args.repeat, "build_s": t_build,
        "single_particle_steps_per_s": n * steps / t_single,
        "batch_particle_steps_per_s": k_var * n * steps / tb,
        "sequential_particle_steps_per_s": k_var * n * steps / ts,
        "batch_over_sequential_time": ratio,
        "batch_s": t_batch, "sequential_s": t_seq, "single_s": t_single,
        "device_bytes_per_sphere": batch.device_bytes() / batch.n,
        # CUDA runs kernels of at most this many streams concurrently (the driver's default 8)
        "cuda_device_max_connections": os.environ.get("CUDA_DEVICE_MAX_CONNECTIONS"),
    }
    print(f"{k_var} variants x {n} spheres on {res['device']}: batch {res['batch_particle_steps_per_s']:.3g}, "
          f"sequential {res['sequential_particle_steps_per_s']:.3g}, one scene alone "
          f"{res['single_particle_steps_per_s']:.3g} particle-steps/s; batch / sequential wall time "
          f"{res['batch_over_sequential_time']:.3f} (median of {args.repeat} alternating rounds of {steps} steps)")
    if args.json:
        with open(args.json, "a") as fh:
            fh.write(json.dumps(res) + "\n")
    return res


def funnel(args) -> dict:
    """The funnel study's presets as one batch (``dt="own"``) against the same scenes built alone,
    ``run`` in alternating rounds (the order swapped every round) after 5 ms of warm-up."""
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "examples"))
    import funnel_study
    from wdem import presets

    made = [funnel_study.make_scene(name, 8) for name in presets.PRESETS]
    batch = wdem.Batch(made).build(device=args.device, dt="own")
    singles = [scene.build(device=args.device, **options) for scene, options in made]
    batch.run(5.0)
    for s in singles:
        s.run(5.0)
    t_batch, t_seq = [], []
    for r in range(args.repeat):
        one = lambda: t_batch.append(_timed(lambda: [batch.run(17.5) for _ in range(4)], args.device))  # noqa: E731
        other = lambda: t_seq.append(_timed(lambda: [[s.run(17.5) for _ in range(4)] for s in singles],  # noqa: E731
                                            args.device))
        for fn in ((one, other) if r % 2 == 0 else (other, one)):
            fn()
    ratio = statistics.median(b / q for b, q in zip(t_batch, t_seq))
    res = {"device": str(wp.get_device(args.device)), "case": "funnel", "variants": len(made), "batch_s": t_batch,
           "singles_s": t_seq, "batch_over_singles_time": ratio}
    print(f"funnel study, {len(made)} presets on {res['device']}: batch / single runs wall time {ratio:.3f} "
          f"(median of {args.repeat} alternating rounds)")
    if args.json:
        with open(args.json, "a") as fh:
            fh.write(json.dumps(res) + "\n")
    return res


if __name__ == "__main__":
    main()
