"""The benchmark record files (docs/benchmarks/*.json), owned here: a JSON list of records, one per measurement,
which every run of a benchmark appends to. The file is written whole or not at all (warpgran.io.write_whole), so
a benchmark killed at any moment keeps every record already there."""

import json
from pathlib import Path

from warpgran.io import write_whole


def read_records(path) -> list:
    """The records in ``path`` (an empty list if it does not exist); a file that is not a JSON list is refused in
    one line. A long benchmark calls it before measuring, so that a bad ``--out`` is not found only at the end."""
    path = Path(path)
    try:
        existing = json.loads(path.read_text()) if path.exists() else []
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise SystemExit(f"{path}: not a readable JSON file ({err}); give another --out") from None
    if not isinstance(existing, list):
        raise SystemExit(f"{path}: not a list of benchmark records; give another --out")
    return existing


def append_records(path, *records: dict) -> list:
    """Append ``records`` to the list in ``path`` (made, with its folder, if absent); returns the whole list.
    The read, extend and write hold an exclusive lock (``fcntl.flock`` on ``.NAME.lock`` beside it), so two
    benchmarks appending to one file at once both keep their records."""
    import fcntl

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(f".{path.name}.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        existing = read_records(path)
        existing.extend(records)
        write_whole(path, json.dumps(existing, indent=1) + "\n")
    return existing
