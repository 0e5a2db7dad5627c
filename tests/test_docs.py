"""The documentation: every public name has a docstring, and the docs site builds with warnings as errors.

The site is built by the command of the README's "Documentation" section,
``python -m sphinx -W -b html docs docs/_build/html``, here into a temporary folder (about 10 s
on a 2-core laptop). It needs the ``docs`` extra (sphinx, myst-parser); without it the build test
is skipped.
"""

import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

import wdem

ROOT = Path(__file__).resolve().parents[1]
UNITS = re.compile(r"\[[^\]]+\]")


def _public_names():
    return [n for n in wdem.__all__ if n != "__version__"]


def test_every_public_name_has_a_docstring():
    missing = [n for n in _public_names() if not inspect.getdoc(getattr(wdem, n))]
    assert not missing, f"public names without a docstring: {missing}"


def test_public_docstrings_state_units():
    # a class or function that takes or returns physical values names its units, e.g. "[length]";
    # the ones listed here have none to state (pure containers or dimensionless transforms)
    unitless = {"spatial_order", "analysis", "verbose"}  # (takes and returns no physical values)
    lacking = [n for n in _public_names() if n not in unitless
               and not UNITS.search(inspect.getdoc(getattr(wdem, n)) or "")]
    assert not lacking, f"public docstrings without units: {lacking}"


def test_analysis_names_have_docstrings_with_units():
    import wdem.analysis as a

    missing = [n for n in a.__all__ if not inspect.getdoc(getattr(a, n))]
    assert not missing, f"wdem.analysis names without a docstring: {missing}"
    unitless = {"lacey_index", "plane_code", "plane_index", "Coordination", "read_vti", "ContactNetwork",
                "coordination_number"}
    lacking = [n for n in a.__all__ if n not in unitless and not UNITS.search(inspect.getdoc(getattr(a, n)))]
    assert not lacking, f"wdem.analysis docstrings without units: {lacking}"


def test_docs_site_builds_without_warnings(tmp_path):
    pytest.importorskip("sphinx")
    pytest.importorskip("myst_parser")
    cmd = [sys.executable, "-m", "sphinx", "-W", "-q", "-b", "html", str(ROOT / "docs"), str(tmp_path / "html")]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    api = (tmp_path / "html" / "api.html").read_text()
    for name in ("Simulation.contacts", "coarse_grain", "ContactNetwork", "lacey_index", "Scene.add_spheres"):
        assert name in api, f"{name} missing from the API reference"
