import os

import pytest
import warp as wp

wp.config.quiet = True


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


def cuda_available() -> bool:
    wp.init()
    return wp.get_cuda_device_count() > 0


def cpu_compiler_available() -> bool:
    """Warp's CPU kernel compiler (a separate library) is present (absent on some CUDA-only installs)."""
    wp.init()
    try:
        from warp._src.context import runtime
    except ImportError:  # another Warp layout: assume present
        return True
    return getattr(runtime, "llvm", True) is not None


requires_cuda = pytest.mark.skipif(not cuda_available(), reason="needs a CUDA device")
requires_cuda_and_cpu = pytest.mark.skipif(not (cuda_available() and cpu_compiler_available()),
                                           reason="needs a CUDA device and Warp's CPU compiler")
