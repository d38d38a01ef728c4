"""Sphinx configuration of the mapf-env documentation (MyST Markdown, autodoc, furo).

Build: ``python -m sphinx -W --keep-going -b html docs docs/_build/html`` (the ``docs`` extra;
the API reference imports every module, so with the ``world-model``, ``rl`` and
``distributed`` extras too, as CI installs them).
The committed result folders under docs/ (experiment files, reports, summaries) are data that
the pages link to and that tests compare with the code; only the pages listed in index.md's
table of contents are documents.
"""

import os
import sys

sys.path.insert(0, os.path.abspath(".."))  # the packages of this checkout, installed or not
os.environ.setdefault("OMP_NUM_THREADS", "1")

project = "mapf-env"
author = "mapf-env contributors"
copyright = "mapf-env contributors, MIT license"
release = "0.1.0"

extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon"]
source_suffix = {".md": "markdown"}
root_doc = "index"
# Committed summaries and reports without a title are data beside the pages, not pages.
exclude_patterns = ["_build", "references_open_n100/*/summary.md", "plot_example",
                    "latent_report_*.md"]
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]

autodoc_default_options = {"members": True, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_ivar = True  # Attributes sections as fields: dataclass fields are documented once

html_theme = "furo"
html_title = "mapf-env"


def _escape_pipes(app, what, name, obj, options, lines):
    """Docstrings write norms as |h| and Markdown tables with pipes: plain text, not RST."""
    lines[:] = [line.replace("|", "\\|") for line in lines]


def setup(app):
    """Register the docstring hook."""
    app.connect("autodoc-process-docstring", _escape_pipes)
