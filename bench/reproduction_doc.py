"""Write the numbers of ``docs/reproduction.md`` from a full ``chmpc reproduce`` run.

Reproduce (from the repository root)::

    chmpc reproduce --out results            # the full grid, not --quick
    python bench/reproduction_doc.py results  # rewrites the block in docs/reproduction.md

Only the block between the page's markers changes (``chmpc.reports.doc_numbers``); the test
``tests/test_analysis.py::test_reproduction_page_quotes_a_full_run`` renders it again from a
fresh computation and fails when the page differs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from chmpc.reports.doc_numbers import replace_block, reproduction_numbers
from chmpc.reports.reproduce import PAPER_SCENARIOS

PAGE = Path(__file__).resolve().parent.parent / "docs" / "reproduction.md"


def main() -> None:
    if len(sys.argv) != 2:
        sys.exit("usage: python bench/reproduction_doc.py RESULTS_DIR")
    out = Path(sys.argv[1])
    t1 = {k: json.loads((out / f"table1_{k}.json").read_text()) for k in PAPER_SCENARIOS}
    f2 = {k: json.loads((out / f"fig2_{k}.json").read_text()) for k in PAPER_SCENARIOS}
    if len(f2["paper"]["rows"]) < 19:
        sys.exit(f"{out}: a --quick run; the page quotes the full grid")
    PAGE.write_text(replace_block(PAGE.read_text(), reproduction_numbers(t1, f2)))
    print(f"wrote the numbers of {out} into {PAGE}")


if __name__ == "__main__":
    main()
