"""Sphinx configuration of the oacmab documentation (``make docs``)."""

from __future__ import annotations

import os
import sys
from importlib.metadata import PackageNotFoundError, version

# The package is installed in the venv (editable); fall back to the source tree.
sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "src")))
# The project's own extension (docs/_ext): the CLI, config and HTTP reference, generated.
sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "_ext")))

project = "oacmab"
author = "oacmab developers"
copyright = "oacmab developers"
try:
    release = version("oacmab")
except PackageNotFoundError:  # pragma: no cover
    release = "0.0.0+unknown"
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "oacmab_reference",
]

# MathJax: use the copy vendored by sphinx-mathjax-offline when it is installed (the built site
# then needs no network); otherwise Sphinx's default CDN copy.
try:
    import importlib

    importlib.import_module("sphinx-mathjax-offline")
except ImportError:  # pragma: no cover
    pass
else:
    extensions.append("sphinx-mathjax-offline")

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
# docs/results is the committed reproduction (its own Markdown files, read on the repository;
# explanation/results.md links to them). reference/_generated holds the tables that
# oacmab_reference writes at build time; the reference pages include them.
exclude_patterns = ["_build", "results", "reference/_generated", "Thumbs.db", ".DS_Store"]

# MyST: $...$ and $$...$$ math, heading anchors for links such as math.md#logit-space-laplace.
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3
myst_dmath_double_inline = True

# autodoc + napoleon (numpydoc-style sections).
autodoc_default_options = {
    "members": True,
    "undoc-members": False,
    "show-inheritance": True,
    "member-order": "bysource",
}
autodoc_typehints = "signature"
autodoc_preserve_defaults = True
autodoc_class_signature = "mixed"
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True

html_theme = "furo"
html_title = f"oacmab {release}"
html_static_path: list[str] = []
