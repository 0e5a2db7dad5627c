"""Sphinx configuration of the wdem documentation (API reference from the docstrings).

Build: ``python -m sphinx -W -b html docs docs/_build/html`` (warnings are errors).
"""

import os
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.join(ROOT, "src"))

project = "wdem"
author = "the wdem authors"
copyright = "the wdem authors"

extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "myst_parser"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build"]
master_doc = "index"
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the docstrings state types and units
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_mock_imports = ["pxr", "trimesh", "meshio", "newton", "lasso"]
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_ivar = True
myst_heading_anchors = 3
suppress_warnings = ["myst.xref_missing", "myst.header", "ref.python", "autodoc.import_object"]
nitpicky = False
html_theme = "alabaster"
html_static_path = []
