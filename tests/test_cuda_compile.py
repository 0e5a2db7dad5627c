"""CUDA code paths that no CPU test runs, compiled for an H100 (sm_90) with Warp's NVRTC on any host.

The rows on CUDA store the default law's history folded into one vector
(``wdem.interactions.mechanics.storage_type``); the CPU runs that path only with ``FOLD_ON_CPU``,
and its CUDA build (fast math, the gather schedule, live marks) only a GPU runs. Compiling the
step, contact-network and packing kernels to PTX catches what the CUDA compiler rejects before a
GPU session finds it. Skipped where Warp has no NVRTC.
"""


import numpy as np
import pytest
import warp as wp

import wdem
from wdem.interactions import mechanics
from wdem.step import StepConfig, make_step_kernels

MAT = wdem.Material(density=2500.0, youngs_modulus=5e6, poisson_ratio=0.3)


def compile_for_h100(module, folder):
    try:
        return wp.compile_aot_module(module, arch=90, use_ptx=True, module_dir=folder)
    except RuntimeError as exc:  # (a Warp build without NVRTC)
        if "nvrtc" in str(exc).lower() or "cuda" in str(exc).lower():
            pytest.skip(f"no NVRTC: {exc}")
        raise


@pytest.mark.parametrize("law", [wdem.ContactModel(fric=0.4, fricr=0.01), wdem.HertzMindlin(restitution=0.5, fric=0.4)],
                         ids=["linear", "hertz"])
def test_the_folded_history_kernels_compile_for_cuda(law, monkeypatch, tmp_path):
    from wdem.analysis.contacts import make_contact_kernels

    monkeypatch.setattr(mechanics, "FOLD_ON_CPU", True)
    scene = wdem.Scene(contact=law)
    scene.add_spheres(np.array([[0.0, 0.0, 0.01], [0.0, 0.0, 0.03]]), 0.01, material=MAT)
    scene.add_plane()
    sim = scene.build(half_list=False)
    assert sim.history_folded
    cfg = StepConfig(types=sim.types, law=sim.law_key, parts=0, n_planes=1, external_force=False, half_list=False,
                     fast_math=True, fold_history=True, live_marks=True)
    kernels = [k for k in make_step_kernels(cfg) if k is not None]
    count, _, fill = make_contact_kernels(sim.types, sim.law_key, 0, 1, False, True)
    for k in kernels + [count, fill]:
        out = compile_for_h100(k.module, str(tmp_path))
        assert out and all(p.exists() for p in out)


def test_the_packing_kernels_compile_for_cuda(tmp_path):
    from wdem.packing import kernels

    out = compile_for_h100(kernels, str(tmp_path))
    assert out and all(p.exists() for p in out)


def test_the_list_build_kernels_with_the_number_kept_at_launch_compile_for_cuda(tmp_path):
    # CUDA's list builds take the number of candidates the count keeps at launch
    # (wdem.neighbors.KEEP_AT_LAUNCH: 0 until the builds come often, then 16); only a GPU runs them
    from wdem.neighbors import KEEP_AT_LAUNCH, make_neighbor_kernels

    scene = wdem.Scene(contact=wdem.ContactModel(fric=0.4, fricr=0.01))
    scene.add_spheres(np.array([[0.0, 0.0, 0.01], [0.0, 0.0, 0.03]]), 0.01, material=MAT)
    scene.add_plane()
    sim = scene.build(half_list=False)
    nk = make_neighbor_kernels(sim.types, True, False, sim.history_type, n_planes=1, keep=KEEP_AT_LAUNCH)
    for k in (nk.count_pairs, nk.fill_pairs):
        out = compile_for_h100(k.module, str(tmp_path))
        assert out and all(p.exists() for p in out)
    with pytest.raises(ValueError, match="keep"):
        make_neighbor_kernels(sim.types, True, False, sim.history_type, n_planes=1, keep=-5)
