"""The results file a benchmark writes with ``--json PATH`` (bench/results/*.json, committed):
the README's performance figures are generated from these files (scripts/readme_figures.py),
never typed.

    {"bench": "bench/NAME.py", "source": "this run: python bench/NAME.py ARGS", "date": ...,
     "load": [1, 5, 15 min load average at the start, at the end], ... the bench's figures}
"""

from __future__ import annotations

import datetime
import json
import os
import sys
from pathlib import Path

_LOAD_START = os.getloadavg()


def write(path: str | Path, bench: str, **figures) -> None:
    """Write ``figures`` (JSON-able) with the command, date and machine load to ``path``."""
    doc = {
        "bench": bench,
        "source": "this run: python " + " ".join([bench, *sys.argv[1:]]),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "load": [list(_LOAD_START), list(os.getloadavg())],
        **figures,
    }
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(p)
    print(f"wrote {p}")
