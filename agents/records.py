"""Per-episode records (JSON lines) on disk, plain or gzipped: the one place that reads them.

Writers (``pz-eval``, pz-study, the benchmarks) write plain ``X.jsonl`` and append to it while a run is
under way; committed records are gzipped (``X.jsonl.gz``, deterministic bytes: :func:`gzip_records`) to
keep the tree small. Every reader goes through :func:`read_records`, which takes either: ``X.jsonl``
where it exists, else ``X.jsonl.gz``; a path given as ``X.jsonl.gz`` is read as given where it exists,
else ``X.jsonl``. Where both exist, a path named ``X.jsonl`` gets the plain file: the one a run appends
to (:func:`open_append` copies the gzipped records into it first, so it holds them all). Standard
library only: no numpy or torch, so ``agents.compare`` and the study's statistics stay light.
"""

from __future__ import annotations

import gzip
import io
import json
from pathlib import Path
from typing import TextIO

GZ = ".gz"


def _plain(path: str | Path) -> Path:
    path = Path(path)
    return path.with_name(path.name[:-len(GZ)]) if path.name.endswith(GZ) else path


def candidates(path: str | Path) -> tuple[Path, Path]:
    """The two forms of a record file, in the order they are read: ``(X.jsonl, X.jsonl.gz)``."""
    plain = _plain(path)
    return plain, plain.with_name(plain.name + GZ)


def records_path(path: str | Path) -> Path | None:
    """The file that holds ``path``'s records: ``X.jsonl`` if it is a file, else ``X.jsonl.gz`` if that
    is, else None. Given as ``X.jsonl.gz``: that file first, then ``X.jsonl``."""
    order = candidates(path)
    if Path(path).name.endswith(GZ):
        order = order[::-1]
    return next((p for p in order if p.is_file()), None)


def records_exist(path: str | Path) -> bool:
    return records_path(path) is not None


def _found(path: str | Path) -> Path:
    found = records_path(path)
    if found is None:
        plain, gz = candidates(path)
        raise FileNotFoundError(f"no per-episode records: neither {plain} nor {gz} exists")
    return found


def _read(found: Path) -> str:
    if found.name.endswith(GZ):
        with gzip.open(found, "rt", encoding="utf-8") as f:
            return f.read()
    return found.read_text(encoding="utf-8")


def read_text(path: str | Path) -> str:
    """The JSON-lines text of ``path`` in either form (FileNotFoundError naming both if neither exists)."""
    return _read(_found(path))


def read_records(path: str | Path, missing_ok: bool = False) -> list[dict]:
    """Per-episode records (one JSON object a line, blank lines skipped) of ``X.jsonl`` or, where that
    is absent, ``X.jsonl.gz``. ``missing_ok``: [] where neither exists (else FileNotFoundError). A line
    that is not JSON raises ValueError naming the file and line."""
    if missing_ok and records_path(path) is None:
        return []
    found = _found(path)
    records = []
    for n, line in enumerate(_read(found).splitlines(), 1):
        if line.strip():
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{found}:{n}: not a JSON record ({exc})") from exc
    return records


def remove_records(path: str | Path) -> None:
    """Delete ``path``'s records in both forms (e.g. the scores of a checkpoint that is trained again)."""
    for p in candidates(path):
        p.unlink(missing_ok=True)


def open_append(path: str | Path) -> TextIO:
    """``X.jsonl`` opened for appending new records. Where only ``X.jsonl.gz`` exists its records are
    written to ``X.jsonl`` first (the gzipped file is left as it is), so that the plain file, which
    readers then take, holds the old records and the new. Never appends to a gzipped file."""
    plain, gz = candidates(path)
    if not plain.exists() and gz.is_file():
        plain.write_text(_read(gz), encoding="utf-8")
    plain.parent.mkdir(parents=True, exist_ok=True)
    return plain.open("a", encoding="utf-8")


def gzip_bytes(data: bytes) -> bytes:
    """``data`` gzipped with fixed header fields (no name, mtime 0): the same bytes on every machine."""
    buf = io.BytesIO()
    with gzip.GzipFile(filename="", mode="wb", fileobj=buf, compresslevel=9, mtime=0) as f:
        f.write(data)
    return buf.getvalue()


def gzip_records(path: str | Path) -> Path:
    """Replace ``X.jsonl`` by ``X.jsonl.gz`` (deterministic bytes; checked to decode to the same bytes
    before the plain file is deleted). Returns the gzipped path."""
    plain, gz = candidates(path)
    data = plain.read_bytes()
    packed = gzip_bytes(data)
    if gzip.decompress(packed) != data:
        raise RuntimeError(f"{plain}: gzip round trip differs")
    gz.write_bytes(packed)
    plain.unlink()
    return gz


def main(argv: list[str] | None = None) -> None:
    """``python -m agents.records gzip FILE.jsonl ...``: gzip committed records in place (see
    :func:`gzip_records`); ``python -m agents.records cat FILE`` prints either form as JSON lines."""
    import argparse

    parser = argparse.ArgumentParser(description="Per-episode record files: gzip them for committing, or print them.")
    parser.add_argument("action", choices=("gzip", "cat"))
    parser.add_argument("files", nargs="+", type=Path)
    args = parser.parse_args(argv)
    for f in args.files:
        if args.action == "gzip":
            print(gzip_records(f))
        else:
            print(read_text(f), end="")


if __name__ == "__main__":
    main()
