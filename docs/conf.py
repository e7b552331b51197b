"""Sphinx configuration of jaxlander's documentation: MyST Markdown pages, an autodoc reference of the
public API. Build: python -m sphinx -W --keep-going -b html docs docs/_build/html"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

project = "jaxlander"
author = "jaxlander contributors"
copyright = "2026, jaxlander contributors"
release = version = "0.1.0"

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.viewcode",
]
source_suffix = {".md": "markdown"}
exclude_patterns = ["_build"]
myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3

# Docstrings mark code with single backticks (Markdown's habit): render them as code.
default_role = "code"
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"show-inheritance": False}
autosummary_generate = False
# Names that the type hints use but the reference does not document.
nitpicky = False

html_theme = "furo"
html_title = "jaxlander"
html_static_path = []
