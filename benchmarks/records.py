"""Result records shared by the benchmark scripts: one JSON object per line, appended."""

from __future__ import annotations

import json
import os


def append_jsonl(path: str | os.PathLike | None, *records: dict) -> None:
    """Append each record as one JSON line to ``path`` (its folder is created); no-op for None."""
    if not path:
        return
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "a") as f:
        for rec in records:
            f.write(json.dumps(rec) + "\n")
