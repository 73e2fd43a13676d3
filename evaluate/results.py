"""Per-episode results on disk: an append-only CSV that survives a killed run, and atomic JSON summaries.

One row per finished episode, written and fsync'ed before ``append`` returns,
so a run killed at any moment keeps every episode it finished; at worst the
last line is cut short, and that fragment is dropped when the file is read or
appended to again. A resumed run asks ``done_keys()`` which (policy, seed)
pairs are already there and skips them; ``append`` refuses a key that is
already stored, so an episode is never recorded twice, and a file that holds
a key twice (edited or concatenated by hand) is refused when it is opened,
naming both lines. ``load_numbered()`` gives each row with its line number,
for callers that check the rows further (``evaluate.cli`` refuses rows of
another experiment).

Every file written here gets the normal mode of a new file (``0o666`` minus
the umask), the temporary file of ``write_json_atomic`` included.

The store has one writer (the process that collects the workers' results).
Values are written with ``str()`` (floats round-trip exactly) and read back as
strings unless a converter is given per field.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from eurobot_gym.files import fsync_dir, write_atomic

logger = logging.getLogger(__name__)

DEFAULT_KEY_FIELDS = ("policy", "seed")


class ResultsFileError(ValueError):
    """An existing results file cannot be used as it is (wrong header, corrupt row)."""


class DuplicateEpisodeError(ValueError):
    """An episode whose key is already stored was appended again."""


def parse_bool(text: str) -> bool:
    """Read back a bool written by ``str()`` (``True``/``False``; also 1/0, yes/no)."""
    t = text.strip().lower()
    if t in ("true", "1", "yes"):
        return True
    if t in ("false", "0", "no"):
        return False
    raise ValueError(f"not a boolean: {text!r}")


class ResultsStore:
    """An append-only CSV of episode results at ``path`` with the columns ``fieldnames``.

    Args:
        path: the CSV file; its folder is created if needed.
        fieldnames: the column names, in order. An existing file must have exactly
            this header, else ResultsFileError names the file and both headers.
        key_fields: the columns that identify an episode (default policy, seed).
        converters: optional per-column parsers applied by ``load()`` and
            ``done_keys()`` (e.g. ``{"seed": int, "score": float}``).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        fieldnames: Sequence[str],
        key_fields: Sequence[str] = DEFAULT_KEY_FIELDS,
        converters: Mapping[str, Callable[[str], Any]] | None = None,
    ) -> None:
        self.path = Path(path)
        self.fieldnames: tuple[str, ...] = tuple(fieldnames)
        self.key_fields: tuple[str, ...] = tuple(key_fields)
        self.converters: dict[str, Callable[[str], Any]] = dict(converters or {})
        if not self.fieldnames:
            raise ValueError("fieldnames is empty")
        if len(set(self.fieldnames)) != len(self.fieldnames):
            raise ValueError(f"fieldnames has duplicates: {list(self.fieldnames)}")
        for name in list(self.key_fields) + list(self.converters):
            if name not in self.fieldnames:
                raise ValueError(f"{name!r} is not one of the fieldnames {list(self.fieldnames)}")
        self._keys: set[tuple[str, ...]] = set()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._repair_and_check()
        self._keys = {self._raw_key(row) for row in self._read_raw_rows()}

    # --- reading -------------------------------------------------------------

    def _complete_bytes(self) -> bytes:
        """The file's bytes up to its last newline (a kill can leave a partial last line)."""
        if not self.path.exists():
            return b""
        data = self.path.read_bytes()
        return data[: data.rfind(b"\n") + 1]

    def _complete_text(self) -> str:
        return self._complete_bytes().decode("utf-8")

    def _ends_mid_line(self) -> bool:
        """Whether the file is non-empty and its last byte is not a newline."""
        if not self.path.exists():
            return False
        with open(self.path, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() == 0:
                return False
            f.seek(-1, os.SEEK_END)
            return f.read(1) != b"\n"

    def _repair_and_check(self) -> None:
        """Drop a partial last line (or a partial header) and check the header."""
        if not self.path.exists():
            return
        size = self.path.stat().st_size
        complete_bytes = self._complete_bytes()
        keep = len(complete_bytes)
        if keep != size:
            logger.warning("%s: dropping %d bytes of an unfinished last line", self.path, size - keep)
            with open(self.path, "r+b") as f:
                f.truncate(keep)
                f.flush()
                os.fsync(f.fileno())
        complete = complete_bytes.decode("utf-8")
        if not complete:
            return
        header = next(csv.reader(io.StringIO(complete.splitlines()[0])))
        if tuple(header) != self.fieldnames:
            raise ResultsFileError(
                f"{self.path}: its header {header} differs from the expected columns {list(self.fieldnames)}; "
                "it was written by another configuration: use another output folder, or delete the file"
            )

    def _read_numbered_raw_rows(self) -> list[tuple[int, dict[str, str]]]:
        """The complete rows with their line numbers in the file (the header is line 1).

        A row with the wrong number of values, or whose key is already on an
        earlier line, is a ResultsFileError naming the file and the line.
        """
        lines = self._complete_text().splitlines()
        rows = []
        first_line: dict[tuple[str, ...], int] = {}
        for number, record in enumerate(csv.reader(lines[1:]), start=2):
            if len(record) != len(self.fieldnames):
                raise ResultsFileError(
                    f"{self.path}, line {number}: {len(record)} values, expected {len(self.fieldnames)}"
                )
            row = dict(zip(self.fieldnames, record))
            key = self._raw_key(row)
            if key in first_line:
                described = ", ".join(f"{k} {v}" for k, v in zip(self.key_fields, key))
                raise ResultsFileError(
                    f"{self.path}, line {number}: duplicate episode ({described}), already on line {first_line[key]}"
                )
            first_line[key] = number
            rows.append((number, row))
        return rows

    def _read_raw_rows(self) -> list[dict[str, str]]:
        return [row for _, row in self._read_numbered_raw_rows()]

    def _convert(self, row: Mapping[str, str], line: int | None = None) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, text in row.items():
            conv = self.converters.get(name)
            try:
                out[name] = conv(text) if conv is not None else text
            except ValueError as err:
                where = f"{self.path}, line {line}" if line is not None else str(self.path)
                raise ResultsFileError(f"{where}: column {name!r}: cannot read {text!r}: {err}") from err
        return out

    def _raw_key(self, row: Mapping[str, Any]) -> tuple[str, ...]:
        return tuple(str(row[k]) for k in self.key_fields)

    def load(self) -> list[dict[str, Any]]:
        """Every complete row in file order, as dicts (values converted where a converter is given)."""
        return [row for _, row in self.load_numbered()]

    def load_numbered(self) -> list[tuple[int, dict[str, Any]]]:
        """Every complete row in file order with its line number in the file (the header is line 1)."""
        return [(number, self._convert(row, number)) for number, row in self._read_numbered_raw_rows()]

    def done_keys(self) -> set[tuple[Any, ...]]:
        """The key tuples (by default (policy, seed)) already stored, converted like ``load()``."""
        keys = set()
        for raw in self._keys:
            row = self._convert(dict(zip(self.key_fields, raw)))
            keys.add(tuple(row[k] for k in self.key_fields))
        return keys

    def contains(self, key: Iterable[Any]) -> bool:
        """Whether an episode with this key (e.g. ``("greedy", 1000)``) is stored; compared as written text."""
        return tuple(str(v) for v in key) in self._keys

    def __len__(self) -> int:
        return len(self._keys)

    # --- writing -------------------------------------------------------------

    def append(self, row: Mapping[str, Any]) -> None:
        """Write one finished episode and fsync it. The row must have exactly the store's columns.

        Raises ValueError naming the column for a missing or unknown column or a
        value containing a line break, and DuplicateEpisodeError for a stored key.
        """
        missing = [k for k in self.fieldnames if k not in row]
        unknown = [k for k in row if k not in self.fieldnames]
        if missing or unknown:
            raise ValueError(f"{self.path}: row has missing columns {missing} and unknown columns {unknown}")
        values = []
        for name in self.fieldnames:
            text = str(row[name])
            if "\n" in text or "\r" in text:
                raise ValueError(f"{self.path}: column {name!r}: value contains a line break: {text!r}")
            values.append(text)
        key = self._raw_key(row)
        if key in self._keys:
            raise DuplicateEpisodeError(f"{self.path}: episode {dict(zip(self.key_fields, key))} is already stored")
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        if self._ends_mid_line():  # another writer was killed mid-line since we opened the file
            self._repair_and_check()
        new_file = not self.path.exists() or self.path.stat().st_size == 0
        if new_file:
            writer.writerow(self.fieldnames)
        writer.writerow(values)
        with open(self.path, "a", encoding="utf-8", newline="") as f:
            f.write(buffer.getvalue())
            f.flush()
            os.fsync(f.fileno())
        if new_file:
            fsync_dir(self.path.parent)
        self._keys.add(key)


def to_jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON types: dataclasses, numpy values, paths, tuples and sets converted;
    non-finite floats become None (JSON has no NaN)."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(asdict(obj))
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (list, tuple, set, frozenset)):
        items = sorted(obj, key=repr) if isinstance(obj, (set, frozenset)) else obj
        return [to_jsonable(v) for v in items]
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    raise TypeError(f"cannot write a {type(obj).__name__} as JSON: {obj!r}")


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` (see ``to_jsonable``) as indented JSON to ``path`` atomically; returns the path.

    The text goes to a temporary file in the same folder, is fsync'ed, then
    replaces ``path`` in one step: a reader sees the old or the new file, never half.
    The file has the normal mode of a new file (``default_file_mode()``), not
    the 0600 of a temporary file.
    """
    text = json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n"
    target = write_atomic(path, text.encode("utf-8"))
    return target
