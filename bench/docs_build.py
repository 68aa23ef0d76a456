"""Time the documentation site's build with Sphinx and, for the choice, with MkDocs.

    python bench/docs_build.py                                # Sphinx, from scratch
    python bench/docs_build.py --mkdocs /tmp/mkvenv/bin/mkdocs --write-doc   # both; docs/site.md

Each build starts from scratch: Sphinx's generated API pages (``docs/generated``), the gallery
(``docs/auto_examples``) and the Monte Carlo example's store (``examples/out/
disturbance_monte_carlo.db``) are removed first, so every example runs.  Sphinx builds this
tree's site (``docs/conf.py``) with ``-W --keep-going``; MkDocs builds the same Markdown pages, an
API page of mkdocstrings over the whole package (``::: chmpc``, NumPy docstrings) and the same
gallery (mkdocs-gallery) with ``--strict``, in a temporary folder (the MkDocs site is not kept).
The MkDocs packages are not in the project's extras: give the ``mkdocs`` of an environment that
has ``mkdocs-material``, ``mkdocstrings[python]`` and ``mkdocs-gallery`` (and chmpc's
dependencies).  Reported per tool: wall and CPU time (user + sys of the build process), the
warnings it printed and whether the build passed its warnings-as-errors mode.  The two run one
after the other in one call, so their ratio is measured under the same load.
"""

from __future__ import annotations

import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from chmpc.reports.doc_numbers import replace_block  # noqa: E402

PAGE = ROOT / "docs" / "site.md"
BEGIN = "<!-- build times: written by `python bench/docs_build.py --mkdocs MKDOCS --write-doc` -->"
END = "<!-- end of the build times written by the benchmark -->"
SPHINX_ONLY = {"index.md", "site.md"}


def _run(cmd: list[str], cwd: Path) -> dict:
    """Wall and CPU seconds of one build, its warnings and its exit status."""
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT / "src"), NO_MKDOCS_2_WARNING="1")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    text = proc.stdout + proc.stderr
    lines = text.replace(f"{ROOT}/", "").splitlines()
    warnings = [ln for ln in lines if re.search(r"\bWARNING\b|\bERROR\b", ln)]
    return {"wall": wall, "cpu": cpu, "warnings": warnings, "rc": proc.returncode}


def _clean() -> None:
    for d in (ROOT / "docs" / "generated", ROOT / "docs" / "auto_examples"):
        shutil.rmtree(d, ignore_errors=True)
    for p in (ROOT / "examples" / "out").glob("disturbance_monte_carlo.db*"):
        p.unlink()


def sphinx() -> dict:
    """Build ``docs/`` with Sphinx into a temporary folder."""
    _clean()
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html"]
        return _run([*cmd, "docs", out], ROOT)


def mkdocs(exe: str) -> dict:
    """Build the same pages, an API page of the whole package and the gallery with MkDocs."""
    _clean()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "docs").mkdir()
        pages = sorted(p.name for p in (ROOT / "docs").glob("*.md") if p.name not in SPHINX_ONLY)
        for name in pages:  # the API page is api.md here (Sphinx's is api.rst)
            text = (ROOT / "docs" / name).read_text().replace("(api.rst)", "(api.md)")
            (tmp / "docs" / name).write_text(text)
        (tmp / "docs" / "index.md").write_text("# chmpc\n")
        (tmp / "docs" / "api.md").write_text(
            "# API reference\n\n::: chmpc\n    options:\n      show_submodules: true\n"
        )
        shutil.copytree(ROOT / "examples", tmp / "examples", ignore=shutil.ignore_patterns("out"))
        shutil.copy(ROOT / "examples" / "GALLERY_HEADER.txt", tmp / "examples" / "README.md")
        nav = "\n".join(f"  - {n}" for n in ["index.md", *pages, "generated/gallery", "api.md"])
        (tmp / "mkdocs.yml").write_text(
            "site_name: chmpc\ntheme:\n  name: material\nplugins:\n  - search\n  - gallery:\n"
            "      examples_dirs: examples\n      gallery_dirs: docs/generated/gallery\n"
            '      filename_pattern: ".*\\\\.py$"\n  - mkdocstrings:\n      handlers:\n'
            f"        python:\n          paths: [{ROOT / 'src'}]\n          options:\n"
            "            docstring_style: numpy\n            show_submodules: true\n"
            f"nav:\n{nav}\n"
        )
        return _run([exe, "build", "--strict"], tmp)  # no -q: it would hide the warnings


def _warning_list(warnings: list[str]) -> str:
    """The MkDocs warnings as a Markdown list (or a line saying there were none)."""
    if not warnings:
        return "\n\nThe MkDocs build printed no warning."
    return "\n\nThe warnings of the MkDocs build:\n\n" + "\n".join(
        f"* `{w.strip()}`" for w in warnings
    )


def _row(name: str, mode: str, r: dict) -> str:
    ok = "passed" if r["rc"] == 0 else f"failed ({len(r['warnings'])} warnings)"
    return f"| {name} | {r['wall']:.1f} s | {r['cpu']:.1f} s | `{mode}`: {ok} |"


def main(argv=None) -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mkdocs", help="an mkdocs executable (with the packages listed above)")
    ap.add_argument("--write-doc", action="store_true", help="write the table into docs/site.md")
    args = ap.parse_args(argv)
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    results = {"Sphinx": ("-W --keep-going", sphinx())}
    if args.mkdocs:
        results["MkDocs"] = ("--strict", mkdocs(args.mkdocs))
        # once more, after MkDocs (the load may change), and so that this tree keeps the
        # gallery and API pages of a Sphinx build
        results["Sphinx, again"] = ("-W --keep-going", sphinx())
    for name, (mode, r) in results.items():
        print(_row(name, mode, r))
        for w in r["warnings"][:20]:
            print("   ", w)
    if args.write_doc:
        if "MkDocs" not in results:
            sys.exit("--write-doc compares the two: give --mkdocs")
        block = (
            f"{BEGIN}\nMeasured by that command on {platform.processor() or platform.machine()}"
            f" ({os.cpu_count()} cores), load average {load} at the start; each build from"
            " scratch (every example runs), Sphinx before and after MkDocs:\n\n"
            "| tool | wall time | CPU time (user + sys) | warnings-as-errors build |\n"
            "|---|---|---|---|\n"
            + "\n".join(_row(n, m, r) for n, (m, r) in results.items())
            + _warning_list(results["MkDocs"][1]["warnings"])
            + f"\n{END}"
        )
        PAGE.write_text(replace_block(PAGE.read_text(), block, BEGIN, END))
        print(f"wrote {PAGE}")


if __name__ == "__main__":
    main()
