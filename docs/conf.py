"""Sphinx configuration of the sb3_cpl documentation (built in CI with warnings as errors:
``python -m sphinx -W --keep-going -b html docs docs/_build/html``)."""

import os
import sys

sys.path.insert(0, os.path.abspath(".."))

from sb3_cpl.version import __version__  # noqa: E402

project = "sb3_cpl"
author = "sb3_cpl developers"
release = version = __version__
extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.viewcode"]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
# the lab notebook is kept verbatim beside the site, not built into it
exclude_patterns = ["_build", "notes/**", "guides/README.md"]  # the guides' index for browsing the repository
html_theme = "sphinx_rtd_theme"
html_title = f"sb3_cpl {version}"
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"show-inheritance": True}
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]
# links from the guides to the notebook (excluded above) and to files of the repository are plain links, not pages
suppress_warnings = ["myst.xref_missing"]
