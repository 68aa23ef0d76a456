"""Sphinx configuration of the chmpc documentation site (``sphinx-build -W --keep-going docs docs/_build/html``).

The pages are the Markdown files of this folder (MyST), the API reference is generated from the
NumPy docstrings of every module of ``chmpc`` (autosummary, recursive: a new module appears
without being listed), and the gallery runs ``examples/*.py`` at build time (sphinx-gallery).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import matplotlib

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))  # the tree's own chmpc, not an installed one
os.environ.setdefault("MPLBACKEND", "Agg")
matplotlib.use("Agg")

import chmpc  # noqa: E402

project = "chmpc"
author = "chmpc developers"
release = version = chmpc.__version__
copyright = "chmpc developers"  # noqa: A001 - Sphinx's name

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = [
    "_build",
    "Thumbs.db",
    ".DS_Store",
    "auto_examples/*.ipynb",
    "auto_examples/*.py",
    "auto_examples/*.zip",
    "auto_examples/*.md5",
    "auto_examples/*.json",
    "sg_execution_times.rst",
]
templates_path = ["_templates"]

# -- Markdown pages (MyST) -------------------------------------------------------------------
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 4  # "theory.md#the-problem" links resolve, as on the code host

# -- API reference ---------------------------------------------------------------------------
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autoclass_content = "class"
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
# "Attributes" as a field list, as written ("solve_times, iterations : ndarray (T,)"): not one
# object description per attribute, which would describe a documented property a second time
napoleon_custom_sections = [("Attributes", "params_style")]
napoleon_preprocess_types = False
# The docstrings name types in words ("ndarray (T, n)", "float or None"); napoleon shows them
# as written instead of resolving each as a cross-reference.
nitpicky = False

# -- Gallery ---------------------------------------------------------------------------------
sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r".*\.py$",  # run every example (not only plot_*.py)
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "remove_config_comments": True,
    "reset_argv": lambda gallery_conf, script_vars: [],  # each script with its defaults
    "matplotlib_animations": False,
    "image_scrapers": ("matplotlib",),
    "abort_on_example_error": True,
    "only_warn_on_example_error": False,
    "show_memory": False,
}

# -- HTML ------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"chmpc {release}"
html_theme_options = {"navigation_with_keys": False, "show_toc_level": 2}
html_static_path: list[str] = []
suppress_warnings = ["config.cache"]  # the gallery's lambda makes the config uncachable

# Ambiguous names in the docstrings' informal types ("ndarray (n_x,)", "name : str"): Sphinx
# would link each word and warn where several attributes share it; they are not references.
suppress_warnings.append("ref.python")


# -- A fix of autosummary's one-line summaries -------------------------------------------------
# autosummary cuts a summary at ". " even inside a literal (``x(0) .. x(T)``), which leaves an
# unclosed literal (a warning); such a summary is the docstring's whole first paragraph instead.
import sphinx.ext.autosummary as _autosummary  # noqa: E402

_extract_summary = _autosummary.extract_summary


def _summary(doc, settings) -> str:
    summary = _extract_summary(doc, settings)
    if summary.count("``") % 2 == 0:
        return summary
    lines = []
    for line in doc:
        if not line.strip():
            if lines:
                break
            continue
        lines.append(line.strip())
    return " ".join(lines)


_autosummary.extract_summary = _summary
