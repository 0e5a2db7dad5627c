"""The simulation core's private state stays private.

Everything outside the core (the ``wdem/simulation/`` package and ``wdem/feature.py``) joins the step
through the public integration API (:mod:`wdem.feature`: the ``Feature`` hooks, ``sim.context``,
``sim.set_launch``, ``sim.stats()``, ...). This test fails if a benchmark, an example, a notebook
or any other module of the package reads or writes a private attribute of a simulation
(``sim._x``, ``self.sim._x``, ``getattr(sim, "_x")``).
"""

import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE = {*(ROOT / "src" / "wdem" / "simulation").glob("*.py"), ROOT / "src" / "wdem" / "feature.py"}
PRIVATE = re.compile(r"(?<![\w.])(?:self\.)?(?:sim|simulation|_sim)\._[A-Za-z]"
                     r"|getattr\(\s*(?:self\.)?(?:sim|simulation)\s*,\s*[\"']_[A-Za-z]")


def _sources():
    for folder in ("benchmarks", "examples", "src/wdem"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path not in CORE:
                yield path, path.read_text()
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(path.read_text())["cells"]
        yield path, "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")


def test_the_pattern_catches_private_access():
    for bad in ("sim._graph = None", "x = self.sim._dt_w", "getattr(sim, '_f_acc')", "f(sim._bufs[0])"):
        assert PRIVATE.search(bad), bad
    for ok in ("sim.context.dt", "sim.invalidate_graph()", "self._sim = sim", "my_sim._x"):
        assert not PRIVATE.search(ok), ok


def test_no_module_outside_the_core_touches_private_simulation_state():
    offenders = []
    for path, text in _sources():
        for k, line in enumerate(text.splitlines(), 1):
            if PRIVATE.search(line):
                offenders.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()}")
    assert not offenders, "private simulation state used outside the core:\n" + "\n".join(offenders)
