"""Registers per thread of wdem's CUDA step and wall kernels, on a host without a GPU.

Each kernel's module is compiled ahead of time for an sm_90 GPU (an H100) to a cubin with Warp's
NVRTC (``wp.compile_aot_module``), and the register count is read from the cubin's ``.nv.info``
attributes (``EIATTR_REGCOUNT``, attribute 0x2f). On the 1M settled bed the H100's driver
reported 96 registers for the default linear law's step kernel with 5 planes (benchmarks/
RESULTS.md), the figure this script gives for it. Registers set how many blocks fit on a
multiprocessor (65,536 registers each), so a variant that crosses a step runs at a lower
occupancy.

    python benchmarks/cuda_registers.py
"""

from __future__ import annotations

import os
import struct
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

import wdem  # noqa: E402
from wdem.interactions import mechanics  # noqa: E402
from wdem.step import StepConfig, make_step_kernels  # noqa: E402

EIATTR_REGCOUNT = 0x2F
EIFMT_SVAL = 0x04


def cubin_registers(path: str) -> list[int]:
    """The EIATTR_REGCOUNT values of a cubin (one per kernel), from its ``.nv.info`` sections."""
    data = open(path, "rb").read()
    if data[:4] != b"\x7fELF":
        raise ValueError(f"{path} is not an ELF cubin")
    shoff = struct.unpack_from("<Q", data, 0x28)[0]
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    sections = [struct.unpack_from("<IIQQQQ", data, shoff + i * shentsize) for i in range(shnum)]
    names_at = sections[shstrndx][4]
    found = []
    for name, _, _, _, offset, size in sections:
        label = data[names_at + name:data.index(b"\0", names_at + name)].decode()
        if not label.startswith(".nv.info"):
            continue
        p = offset
        while p + 4 <= offset + size:
            fmt, attr = data[p], data[p + 1]
            if fmt == EIFMT_SVAL:
                length = struct.unpack_from("<H", data, p + 2)[0]
                if attr == EIATTR_REGCOUNT:
                    found.append(struct.unpack_from("<II", data, p + 4)[1])
                p += 4 + length
            else:
                p += 4  # (EIFMT_BVAL, EIFMT_HVAL: four bytes in all)
    return found


def registers(kernel, arch: int = 90) -> int:
    with tempfile.TemporaryDirectory() as d:
        paths = wp.compile_aot_module(kernel.module, arch=arch, use_ptx=False, module_dir=d)
        counts = [c for p in paths for c in cubin_registers(str(p))]
    return max(counts) if counts else -1


def step_kernel(law, n_planes: int, walls: bool):
    """The CUDA step kernel (full lists, fast math, folded history, live marks) of a law."""
    scene = wdem.Scene(contact=law)
    scene.add_spheres(np.array([[0.0, 0.0, 0.01], [0.0, 0.0, 0.03]]), 0.01,
                      material=wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3))
    scene.add_plane()
    sim = scene.build(half_list=False)
    cfg = StepConfig(types=sim.types, law=sim.law_key, parts=0, n_planes=n_planes, external_force=False,
                     half_list=False, fast_math=True, fold_history=sim.history_folded, live_marks=True,
                     extra_forces=walls)
    return make_step_kernels(cfg)[1]


def main() -> None:
    wp.config.quiet = True
    mechanics.FOLD_ON_CPU = True  # (CUDA's folded history record, built here on the CPU)
    hooke = wdem.ContactModel(ndamp=0.215, tdamp=0.215, fric=0.5, fricr=0.01, normk=-3000.0, sheark=2.0 / 7.0)
    laws = {"linear (resolved)": hooke, "linear (plain)": wdem.ContactModel(
        ndamp=0.215, tdamp=0.215, fric=0.5, fricr=0.01, normk=-3000.0, sheark=2.0 / 7.0, scheme="plain"),
        "hertz-mindlin": wdem.HertzMindlin(restitution=0.5, fric=0.5, fricr=0.01)}
    for name, law in laws.items():
        for planes, walls in ((5, False), (5, True), (0, True)):
            regs = registers(step_kernel(law, planes, walls))
            print(f"step kernel, {name}, {planes} planes{', mesh walls' if walls else ''}: {regs} registers",
                  flush=True)
    import flowing

    xd, rd, r_drum = flowing.drum_fill(2000)
    sim = flowing.drum_scene(xd, rd, r_drum, 1.5, 0.01).build(device="cpu", dt=1e-5)
    print(f"mesh-wall contact kernel (a turning drum): {registers(sim.walls.kernels.contacts)} registers", flush=True)


if __name__ == "__main__":
    main()
