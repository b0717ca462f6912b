"""Sphinx configuration of the hwks_lab site: ``python -m sphinx -W docs docs/_build/html``."""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))            # the checkout's hwks_lab, not an installed copy
sys.path.insert(0, str(DOCS / "_ext"))

import hwks_lab  # noqa: E402

# The build runs the notebooks and the verbs on the embedded samples; what it writes stays in
# docs/_build and docs/generated (not committed), never in data_samples/ or the user's cache
# (the caller's HWKS_LAB_CACHE wins when set).
BUILD = DOCS / "_build"
os.environ.setdefault("HWKS_LAB_CACHE", str(BUILD / ".hwks_cache"))
os.environ["HWKS_LAB_SAMPLES"] = str(ROOT / "data_samples")
os.environ["HWKS_LAB_STUDY_OUT"] = str(BUILD / ".notebook_study")
os.environ.pop("HWKS_LAB_REAL_DATA", None)  # the site shows the samples only, on any machine

import matplotlib  # noqa: E402

matplotlib.use("Agg")  # this process draws files only; the notebooks' kernels draw inline:
os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"

project = "hwks_lab"
author = "the hwks_lab authors"
copyright = "the hwks_lab authors, BSD-3-Clause"
release = version = hwks_lab.__version__

extensions = [
    "sphinx.ext.autodoc",
    "numpydoc",
    "myst_nb",
    "hwks_mathml",     # equations as MathML: no MathJax download, readable offline
    "hwks_generate",   # CLI, plugin, API and output pages generated from the code
]

exclude_patterns = ["_build", "README.md", "**.ipynb_checkpoints", "Thumbs.db", ".DS_Store"]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"
# every reference to an hwks_lab object must resolve (a renamed function breaks the build);
# references to other libraries' objects are not checked (no intersphinx: no network)
nitpicky = True
nitpick_ignore_regex = [(r"py:.*", r"(?!hwks_lab\.).*")]
suppress_warnings = ["myst.header"]

# -- API pages: autodoc + numpydoc ------------------------------------------------------
autodoc_member_order = "bysource"
autodoc_typehints = "none"          # the numpydoc sections say the types (with shapes)
autodoc_default_options = {"show-inheritance": True}
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_validation_checks: set = set()

# -- notebooks: executed at build time, cached between builds ---------------------------
nb_execution_mode = os.environ.get("HWKS_DOCS_EXECUTE", "cache")
nb_execution_cache_path = str(BUILD / ".jupyter_cache")
nb_execution_timeout = 600
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_merge_streams = True
# 3D widgets need a live kernel: the pages show their text summary, not a dead canvas, and
# load no widget JavaScript from a CDN
nb_ipywidgets_js: dict = {}
nb_mime_priority_overrides = [("*", "application/vnd.jupyter.widget-view+json", None),
                              ("*", "application/vnd.jupyter.widget-state+json", None)]
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3

# -- HTML: furo, every asset local (navigation and search work offline) -----------------
html_theme = "furo"
html_title = f"hwks_lab {release}"
html_static_path = ["_static"]
html_math_renderer = "mathml"
html_show_sourcelink = False
html_copy_source = False
