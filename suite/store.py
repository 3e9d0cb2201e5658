"""The results store: one folder per run, keyed by its spec hash, every file written atomically.

    <root>/<benchmark>/<run_id>/spec.json          the RunSpec
                               iterations.jsonl    one IterationRecord per line, appended as each iteration ends
                               curve.jsonl         learning-curve rows (deep learners), appended likewise
                               status.json         running | done | failed, error, provenance, times
                               rollout.jsonl       the final policy's first eval episode (deep learners)
                               origin.json         the preset, experiment and entry that created the run
                               checkpoint/         the algorithm's resumable state

status.json carries the store's `schema` number (a run without one predates it and reads as schema 1). A run whose
files do not parse, do not match their schema or their folder's hash is unreadable: reported, never reported on; so is
a folder whose spec.json is gone while its status or records remain.

The two logs are strict JSON lines (an undefined number is `null`, never `NaN`), appended and fsynced one iteration at a
time, so a run's cost stays linear in its iterations; a kill mid-append leaves at most a torn last line (no newline),
which reading drops, as a database drops the torn tail of its log, and the next attempt rewrites once before appending.
"""

from __future__ import annotations

import errno
import fcntl
import glob
import json
import math
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from icrl_bench.suite.origin import RunOrigin
from icrl_bench.suite.records import IterationRecord
from icrl_bench.suite.spec import RunSpec

ROLLOUT_FILE = "rollout.jsonl"
DIAGNOSTICS_FILE = "diagnostics.json"
"""An algorithm's own named numbers about its run (a JSON object of name -> number), shown above the env's
leaderboard as the mean over seeds per configuration: e.g. how well a learned safety model fits its data."""
_OWN_FILES = ("spec.json", "status.json", "iterations.jsonl", "curve.jsonl", "checkpoint")
ORIGIN_FILE = "origin.json"
"""The run's RunOrigin, written before the run starts (so, unlike the files above, it alone is no started run)."""
"""Beside the records: one row per step of the final policy's first evaluation episode (the v_x(t) figure)."""
STORE_SCHEMA = 1
"""The layout of a run folder and its records; bumped when a change makes old runs unreadable."""
_STATUSES = {"new", "running", "done", "failed", "interrupted"}
_NO_PERMISSION = "no permission: fix the folder's permissions"
_HINTS = {errno.ENOSPC: "the disk is full: free space on it", errno.EDQUOT: "the disk quota is used up: free space",
          errno.EACCES: _NO_PERMISSION, errno.EPERM: _NO_PERMISSION, errno.EROFS: "the filesystem is read-only",
          errno.ENOTDIR: "a file stands where a folder is needed"}


class StoreWriteError(OSError):
    """A file could not be written (full disk, no permission): the command stops; what was written before is kept."""

    def __str__(self) -> str:
        return str(self.strerror)


class CorruptRun(ValueError):
    """A run folder whose files do not parse or do not match the schema (truncated, edited by hand, older schema)."""


def write_failure(path: Path, exc: OSError) -> StoreWriteError:
    """The error for a failed write of `path`: the reason and how to go on (or `exc` itself if it is one already)."""
    if isinstance(exc, StoreWriteError):
        return exc
    hint = _HINTS.get(exc.errno or 0, "check the disk and the folder")
    return StoreWriteError(exc.errno, f"cannot write {path}: {exc.strerror or exc} ({hint}, or choose another folder); "
                                      f"everything written before is kept: run the same command again to go on")


def atomic_write(path: Path, text: str) -> None:
    """Write to a temporary file beside `path`, fsync, then rename: a crash or a full disk leaves the old file intact."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    except OSError as exc:
        raise write_failure(path, exc) from exc
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise write_failure(path, exc) from exc
        raise


def _strict(value: Any) -> Any:
    """`value` with every non-finite float replaced by None, so that it encodes as strict JSON (null, not NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict(v) for v in value]
    return value


def _jsonl(rows: list[dict[str, Any]]) -> str:
    return "".join(json.dumps(_strict(r), allow_nan=False) + "\n" for r in rows)


def _nan_for_null(row: dict[str, Any]) -> dict[str, Any]:
    """A curve row as the learner logged it: the log's null is the encoding of an undefined number (NaN)."""
    return {k: math.nan if v is None else v for k, v in row.items()}


def append_lines(path: Path, text: str) -> None:
    """Append `text` (whole lines) to `path` and fsync: a crash can tear only the last line, which reading drops."""
    try:
        with os.fdopen(os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644), "a") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        raise write_failure(path, exc) from exc


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise CorruptRun(f"{path.name}: cannot be read: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise CorruptRun(f"{path.name}: not valid JSON at line {exc.lineno}, column {exc.colno} ({exc.msg}): truncated "
                         f"or edited by hand") from exc


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The rows of a JSON-lines file ([] if there is none); a line that does not parse raises CorruptRun, but for a
    torn last line (no newline after it: a kill during an append), which is dropped."""
    if not path.exists():
        return []
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise CorruptRun(f"{path.name}: cannot be read: {exc}") from exc
    lines = text.split("\n")[:-1]  # the part after the last newline is empty, or a torn line
    rows = []
    for n, line in enumerate(lines, 1):
        if not line:
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise CorruptRun(f"{path.name} line {n}: not valid JSON ({exc.msg}): truncated or edited by hand") from exc
        if not isinstance(row, dict):
            raise CorruptRun(f"{path.name} line {n}: a row must be a JSON object, got {line[:40]}")
        rows.append(row)
    return rows


def _torn_line(path: Path) -> int | None:
    """The number of a log's torn last line (the file does not end with a newline), or None."""
    try:
        with open(path, "rb") as f:
            if f.seek(0, os.SEEK_END) == 0:
                return None
            f.seek(-1, os.SEEK_END)
            if f.read(1) == b"\n":
                return None
            f.seek(0)
            return f.read().count(b"\n") + 1
    except FileNotFoundError:
        return None


class RunDir:
    """One run's folder in the store."""

    def __init__(self, path: Path) -> None:
        self.path = path

    @property
    def checkpoint_dir(self) -> Path:
        return self.path / "checkpoint"

    def spec(self) -> RunSpec:
        if orphaned := self._orphaned():
            raise CorruptRun(orphaned)
        data = _read_json(self.path / "spec.json")
        try:
            return RunSpec.from_dict(data)
        except (KeyError, TypeError, ValueError) as exc:
            raise CorruptRun(f"spec.json: not a run spec ({type(exc).__name__}: {exc})") from exc

    def write_spec(self, spec: RunSpec) -> None:
        atomic_write(self.path / "spec.json", json.dumps(spec.to_dict(), indent=2, sort_keys=True))

    def _orphaned(self) -> str | None:
        """Why a folder without spec.json that still holds the run's other files is unreadable (None if it holds none:
        a run not started yet). The store writes spec.json first, so only a deletion or a move gets here."""
        if (self.path / "spec.json").exists():
            return None
        left = [name for name in _OWN_FILES if (self.path / name).exists()]
        return (f"spec.json is missing (deleted or moved?) but the folder holds {', '.join(left)}: without its spec the "
                f"run is no configuration's, and never counts as done") if left else None

    def status(self) -> dict[str, Any]:
        """status.json ({"status": "new"} before the run starts); CorruptRun when it does not check, or the spec is gone."""
        if orphaned := self._orphaned():
            raise CorruptRun(orphaned)
        p = self.path / "status.json"
        status = _read_json(p) if p.exists() else {"status": "new"}
        if not isinstance(status, dict) or status.get("status") not in _STATUSES:
            found = status.get("status") if isinstance(status, dict) else status
            raise CorruptRun(f"status.json: `status` must be one of {', '.join(sorted(_STATUSES))}, not {found!r:.60}")
        schema = status.get("schema", 1)
        if schema != STORE_SCHEMA:
            age = "an older" if isinstance(schema, int) and schema < STORE_SCHEMA else "a newer (or unknown)"
            raise CorruptRun(f"status.json: written with {age} store schema ({schema!r}); this icrl-bench reads schema "
                             f"{STORE_SCHEMA}: report it with the icrl-bench that wrote it, or recompute it")
        return status

    def state(self) -> str:
        """The run's status, or `stale` for a run marked running whose process is gone (its lock is free: the kernel
        releases a dead holder's flock, so kill -9, a lost node or a reboot all read as stale, never as running)."""
        status = self.status()["status"]
        return "stale" if status == "running" and not self.held() else status

    def held(self) -> bool:
        """Whether a live process holds this run's lock (False when there is no lock file)."""
        try:
            fd = os.open(self.path / ".lock", os.O_RDONLY)
        except OSError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        finally:
            os.close(fd)  # closing drops the probe's own lock, if it got one
        return False

    def write_status(self, status: dict[str, Any]) -> None:
        atomic_write(self.path / "status.json", json.dumps({**status, "schema": STORE_SCHEMA}, indent=2, sort_keys=True))

    def records(self) -> list[IterationRecord]:
        records = []
        for n, row in enumerate(_read_jsonl(self.path / "iterations.jsonl"), 1):
            try:
                records.append(IterationRecord.from_dict(row))
            except ValueError as exc:
                raise CorruptRun(f"iterations.jsonl line {n}: {exc}") from exc
        return records

    def write_records(self, records: list[IterationRecord]) -> None:
        """Replace the whole log (once per attempt, where a resume drops records); `append_records` after that."""
        atomic_write(self.path / "iterations.jsonl", _jsonl([r.to_dict() for r in records]))

    def append_records(self, records: list[IterationRecord]) -> None:
        append_lines(self.path / "iterations.jsonl", _jsonl([r.to_dict() for r in records]))

    def write_artifact(self, name: str, text: str) -> None:
        """A file an algorithm keeps beside its records (a plain name in the run's folder, written atomically)."""
        if Path(name).name != name or name in (*_OWN_FILES, ORIGIN_FILE) or name.startswith("."):
            raise ValueError(f"artifact name {name!r}: a plain file name, not one of the store's own "
                             f"({', '.join((*_OWN_FILES, ORIGIN_FILE))})")
        atomic_write(self.path / name, text)

    def origin(self) -> RunOrigin | None:
        """Where the run came from (None for a run created before runs recorded it)."""
        path = self.path / ORIGIN_FILE
        if not path.exists():
            return None
        try:
            return RunOrigin.from_dict(_read_json(path))
        except (TypeError, ValueError) as exc:
            raise CorruptRun(f"{ORIGIN_FILE}: not a run origin ({exc})") from exc

    def record_origin(self, origin: RunOrigin) -> None:
        """Write the run's origin unless it has one: the first command that created the run made it."""
        if not (self.path / ORIGIN_FILE).exists():
            atomic_write(self.path / ORIGIN_FILE, json.dumps(origin.to_dict(), indent=2, sort_keys=True))

    def curve(self) -> list[dict[str, Any]]:
        return [_nan_for_null(row) for row in _read_jsonl(self.path / "curve.jsonl")]

    def write_curve(self, rows: list[dict[str, Any]]) -> None:
        atomic_write(self.path / "curve.jsonl", _jsonl(rows))

    def append_curve(self, rows: list[dict[str, Any]]) -> None:
        if rows:
            append_lines(self.path / "curve.jsonl", _jsonl(rows))

    def problem(self) -> str | None:
        """Why this run cannot be read or reported (each file parsed and checked against the schema), or None."""
        if not (self.path / "spec.json").exists():  # not started yet (at most its lock file is there), or orphaned
            return self._orphaned()
        try:
            spec, status, records = self.spec(), self.status(), self.records()
            self.curve()
            self.origin()
            _read_jsonl(self.path / ROLLOUT_FILE)
        except CorruptRun as exc:
            return str(exc)
        if spec.run_id != self.path.name:
            return (f"spec.json: its spec hashes to {spec.run_id}, not to its folder name {self.path.name} "
                    f"(edited by hand, or moved)")
        if status["status"] == "done":  # a finished run's logs end whole: a torn line there is damage, not a kill
            for name in ("iterations.jsonl", "curve.jsonl"):
                if (n := _torn_line(self.path / name)) is not None:
                    return (f"{name} line {n}: torn (the file ends inside it) but status.json says `done`: truncated or "
                            f"edited by hand")
        for n, record in enumerate(records):
            if record.k != n:
                return f"iterations.jsonl line {n + 1}: k = {record.k}, expected {n} (iterations 0, 1, ... in order)"
        if len(records) > spec.budget.iterations or (status["status"] == "done" and len(records) != spec.budget.iterations):
            return (f"iterations.jsonl: holds {len(records)} of the run's {spec.budget.iterations} iterations, "
                    f"but status.json says `{status['status']}`")
        return None

    @contextmanager
    def lock(self) -> Iterator[bool]:
        """An exclusive, non-blocking lock on the run: yields False when another process holds it."""
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            lock_file = open(self.path / ".lock", "w")
        except OSError as exc:
            raise write_failure(self.path / ".lock", exc) from exc
        with lock_file as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                yield False
                return
            try:
                yield True
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)


class ResultsStore:
    """All runs under one root folder."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def run(self, spec: RunSpec) -> RunDir:
        return RunDir(self.root / spec.benchmark / spec.run_id)

    def folders(self, benchmark: str | None = None) -> Iterator[RunDir]:
        """Every run folder that holds any of the store's own files, readable or not (cheap: nothing in it is read);
        a folder that holds only its lock is a run not started yet, and left out."""
        pattern = f"{glob.escape(benchmark)}/*/" if benchmark else "*/*/"
        for folder in sorted(self.root.glob(pattern)):
            if any((folder / name).exists() for name in _OWN_FILES):
                yield RunDir(folder)

    def runs(self, benchmark: str | None = None) -> Iterator[RunDir]:
        """Every readable run folder (see `unreadable`), optionally of one benchmark only."""
        return (run for run in self.folders(benchmark) if run.problem() is None)

    def unreadable(self, benchmark: str | None = None) -> list[tuple[RunDir, str]]:
        """The run folders left out of `runs`, each with the reason: truncated, edited by hand, another schema."""
        return [(run, problem) for run in self.folders(benchmark) if (problem := run.problem()) is not None]

    def check_writable(self) -> None:
        """Raise StoreWriteError now, before any run starts, if the store's folder cannot be written."""
        probe = self.root / ".write-test"
        atomic_write(probe, "")
        probe.unlink()

    def benchmarks(self) -> list[str]:
        return sorted({r.path.parent.name for r in self.runs()})
