"""A parameter study with ``wdem.study``: the drop test of paper Fig. 2 swept over NDAMP.

    python examples/parameter_study.py                        # here, one variant after another
    python examples/parameter_study.py --workers 2            # a Dask LocalCluster of 2 processes
    python examples/parameter_study.py --scheduler tcp://HOST:8786 --device cuda:0   # a cluster

Each variant drops a sphere (r = 5 cm) from 1 m onto a fixed one with its own NDAMP and measures
the first bounce height ``h1`` and the restitution coefficient ``e = sqrt(h1 / 1 m)``. The
variants are independent scenes, so ``wdem.study.run`` spreads them over the workers of a Dask
cluster when one is given (``--workers N`` starts a local one; ``--scheduler`` joins a running
one, see the user guide page "Parameter studies") and returns them in order either way. Writes
``parameter_study.png`` (the gaps against time, and e against NDAMP beside the textbook
restitution of an unclamped linear spring-dashpot), ``parameter_study.json`` and, with usd-core,
``parameter_study.usdc`` (every variant's drop side by side, one prototype per NDAMP).
"""

from __future__ import annotations

import argparse
import json
import math
import os

import numpy as np

import wdem
import wdem.study as study

R = 0.05  # sphere radius [m]
GAP0 = 1.0  # drop height [m]


def drop(ndamp: float, duration: float = 1.0, device: str = "cpu", samples_per_s: float = 500.0,
         fps: float = 50.0) -> dict:
    """One variant: the drop with NDAMP ``ndamp`` for ``duration`` s on ``device``. Returns the gap
    between the spheres against time [s, m], the first bounce height [m] (NaN if none yet), the
    restitution coefficient and the moving sphere's height at ``fps`` frames per second [m]."""
    mat = wdem.Material(density=2500.0, youngs_modulus=1.5e10, poisson_ratio=0.3)
    scene = wdem.Scene(gravity=(0.0, 0.0, -9.81), contact=wdem.ContactModel(ndamp=ndamp))
    scene.add_spheres([[0, 0, 0], [0, 0, 2 * R + GAP0]], R, material=mat, fixed=np.array([True, False]))
    m = 4.0 / 3.0 * math.pi * R**3 * mat.density
    kn = 0.01 * mat.bulk_modulus * R / 2.0
    sim = scene.build(device=device, dt=math.pi * math.sqrt(m / kn) / 100)  # 100 steps per contact
    every = max(1, int(round(1.0 / (samples_per_s * sim.dt))))
    t, gap = [0.0], [GAP0]
    while sim.time < duration:
        sim.step(every)
        t.append(sim.time)
        gap.append(float(sim.positions()[1, 2]) - 2 * R)
    t, gap = np.array(t), np.array(gap)
    apex = [gap[k] for k in range(1, len(gap) - 1) if gap[k - 1] < gap[k] >= gap[k + 1] and gap[k] > 1e-6]
    h1 = float(apex[0]) if apex else float("nan")
    frames = np.interp(np.arange(0.0, duration, 1.0 / fps), t, gap) + 2 * R
    return {"ndamp": ndamp, "t": t, "gap": gap, "bounce": h1, "restitution": math.sqrt(h1 / GAP0),
            "z_frames": frames, "fps": fps}


def textbook_restitution(z: np.ndarray) -> np.ndarray:
    """``e = exp(-pi z / sqrt(1 - z^2))`` of a linear spring-dashpot acting over the whole overlap
    (wdem's default clamps the tensile dashpot force, which ends the contact a little earlier)."""
    return np.exp(-np.pi * z / np.sqrt(1.0 - z * z))


def write_usd(path: str, results) -> None:
    from wdem.io import open_usd

    names = [f"ndamp_{r['ndamp']:g}".replace(".", "_") for r in results]
    writer = open_usd(path, prototypes=names, fps=results[0]["fps"])
    if writer is None:
        return
    k = len(results)
    ids = np.arange(2 * k)
    proto = np.repeat(np.arange(k), 2)
    with writer:
        for f in range(min(len(r["z_frames"]) for r in results)):
            x = np.zeros((2 * k, 3))
            x[:, 0] = proto * 3.0 * R  # the variants side by side along x
            x[1::2, 2] = [r["z_frames"][f] for r in results]
            writer.write(f / results[0]["fps"], x, R, ids=ids, proto_indices=proto)
    print(f"wrote {path}")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu", help="the variants' device (on each worker: cuda:0 under dask-cuda)")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=float, default=1.0, help="simulated time per variant [s]")
    ap.add_argument("--ndamp", type=float, nargs="+", default=[0.1, 0.3, 0.5, 0.7, 0.9])
    ap.add_argument("--scheduler", default=None, help="address of a running Dask scheduler (tcp://HOST:8786)")
    ap.add_argument("--workers", type=int, default=0, help="start a Dask LocalCluster of this many processes")
    ap.add_argument("--no-usd", action="store_true", help="skip the USD output")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    variants = study.grid(drop, fixed={"duration": args.duration, "device": args.device}, ndamp=args.ndamp)
    client = cluster = None
    if args.scheduler or args.workers:
        from dask.distributed import Client, LocalCluster

        if args.scheduler:
            client = Client(args.scheduler)
        else:
            cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, dashboard_address=None)
            client = Client(cluster)
    try:
        res = study.run(variants, client=client)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    print(f"{len(res)} variants in {res.wall_s:.1f} s ({res.where})")
    for r in res:
        print(f"NDAMP {r['ndamp']:.2f}: first bounce {r['bounce']:.4g} m, e = {r['restitution']:.3f} "
              f"(unclamped linear dashpot {textbook_restitution(np.array(r['ndamp'])):.3f})")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    for r in res:
        ax.plot(r["t"], r["gap"], label=f"NDAMP = {r['ndamp']:g}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("gap between the spheres [m]")
    ax.set_title("Drop from 1 m, one variant per NDAMP")
    ax.legend()
    z = np.array(res.column("ndamp"))
    bx.plot(z, res.column("restitution"), "o-", label="wdem (first bounce)")
    zz = np.linspace(0.0, 0.95, 100)
    bx.plot(zz, textbook_restitution(zz), "--", label="linear spring-dashpot, unclamped")
    bx.set_xlabel("NDAMP [-]")
    bx.set_ylabel("restitution coefficient e [-]")
    bx.set_title(f"wdem.study: {len(res)} variants, {res.where}")
    bx.legend()
    fig.tight_layout()
    path = os.path.join(args.out, "parameter_study.png")
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")
    if not args.no_usd:
        write_usd(os.path.join(args.out, "parameter_study.usdc"), list(res))
    rec = {"ndamp": z.tolist(), "bounce_m": res.column("bounce"), "restitution": res.column("restitution"),
           "wall_s": res.wall_s, "where": res.where, "duration_s": args.duration, "device": args.device}
    with open(os.path.join(args.out, "parameter_study.json"), "w") as fh:
        json.dump(rec, fh, indent=1)
    return rec


if __name__ == "__main__":
    main()
