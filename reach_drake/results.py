"""One results writer for every command: atomic files, partial markers, resume.

A command that produces results row by row (a study's trials, a benchmark's users)
opens a :class:`ResultsRun` on its output folder and:

* checks up front that the folder can be written (:func:`prepare_out_dir`), so no work
  is lost to a read-only or mistyped ``--out``;
* appends each finished row to ``OUT/rows.jsonl`` (one JSON object a line, flushed and
  fsynced), the run's durable log; the first line is a header with the command and a
  hash of its configuration;
* rewrites ``OUT/results.json`` atomically (temporary file + ``os.replace``) whenever it
  likes, with ``"complete": false`` and progress counts until the last row is in;
* on ``--resume`` reads the rows back (a torn last line from a killed process is dropped)
  and skips the keys already done; a run with a different configuration is refused, so
  rows of two configurations never mix.

The same seed then gives the same final results as an uninterrupted run, provided each
row's randomness depends on its key and not on how many rows ran before it in this
process (every command here seeds per row).

Pure standard library; no Drake, no torch.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable

ROWS_FILE = "rows.jsonl"
RESULTS_FILE = "results.json"
FORMAT_VERSION = 1


class UserError(Exception):
    """A problem with what the user gave (a file, a flag, an output folder).

    ``reach-drake`` prints it as one line ``reach-drake CMD: error: MESSAGE`` and exits
    with status 2; the message must name the bad value or file."""


class InputFileError(UserError, ValueError):
    """A bad input file or folder (unreadable, wrong format or shape); the message names
    it. Also a ``ValueError``, so library callers that catch ``ValueError`` keep working."""


class MissingInputError(InputFileError, FileNotFoundError):
    """An input file or folder that does not exist (also a ``FileNotFoundError``)."""


# ------------------------------------------------------------------ atomic files
def _json_default(x):
    # numpy scalars and arrays without importing numpy here
    if hasattr(x, "tolist"):
        return x.tolist()
    if hasattr(x, "item"):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _clean(x):
    """NaN and infinities become None (JSON has no NaN); containers are copied."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):
        return _clean(x.tolist())
    return x


def to_json(data: Any) -> str:
    """``data`` as strict JSON text (NaN -> null, numpy -> lists), indented."""
    return json.dumps(_clean(data), indent=2, default=_json_default, allow_nan=False)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Mode of files written here: what open() would give (0666 less the process's umask).
_FILE_MODE = 0o666 & ~_umask()


def atomic_write_bytes(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that a reader sees the old file or the new one,
    never half of one (temporary file in the same folder, fsync, ``os.replace``)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, _FILE_MODE)  # mkstemp makes 0600; results are meant to be read by others
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def atomic_write_figure(path: Path | str, fig, **savefig_kwargs) -> Path:
    """Save a matplotlib figure to ``path`` atomically (:func:`atomic_write_bytes`), in the
    format its suffix names; ``savefig_kwargs`` go to ``fig.savefig`` (dpi, bbox_inches)."""
    import io

    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip(".") or "png", **savefig_kwargs)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_write_text(path: Path | str, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path | str, data: Any) -> Path:
    return atomic_write_text(path, to_json(data) + "\n")


def finish_json(path: Path | str | None, data: dict, started: float) -> None:
    """A script's last write: ``data`` gets ``"wall_s"`` (seconds since ``started``, a
    ``time.time()``) and ``"complete": true`` and is written atomically to ``path``, which
    is then printed (``path`` None: only the two fields are set). For the diagnosis scripts
    that rewrite one JSON file after each unit with ``"complete": false``."""
    import time

    data["wall_s"] = time.time() - started
    data["complete"] = True
    if path is not None:
        atomic_write_json(path, data)
        print(f"wrote {path}")


def resume_json(path: Path | str, settings: dict, *, key: str = "settings",
                option: str = "--out") -> dict | None:
    """What a killed run of a one-file script left in ``path`` (its last atomic write),
    for ``--resume``: None when there is no file; the data when what it recorded under
    ``key`` equals ``settings`` (the arguments that decide the results); otherwise a
    :class:`UserError` naming the file and the first setting that differs (rows of two
    configurations never mix). An unreadable file is also a UserError."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"{option} {path}: cannot resume from it ({e})") from None
    old = data.get(key) if isinstance(data, dict) else None
    want = json.loads(to_json(settings))  # as it would be written
    if old != want:
        if not isinstance(old, dict):
            raise UserError(f"{option} {path}: cannot resume from it (no \"{key}\" recorded)")
        key = next(k for k in sorted(set(old) | set(want)) if old.get(k) != want.get(k))
        raise UserError(f"{option} {path} was written with {key} = {old.get(key)!r}, not {want.get(key)!r}; "
                        "use another file or the same arguments")
    return data


def config_hash(config: dict) -> str:
    """A short stable hash of a JSON-able configuration."""
    text = json.dumps(_clean(config), sort_keys=True, default=_json_default, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# ------------------------------------------------------------------ output checks
def prepare_out_dir(out: Path | str, *, option: str = "--out") -> Path:
    """Create the output folder ``out`` (and parents) and check it can be written.

    Raises :class:`UserError` naming ``out`` when it is an existing file, cannot be
    created, or is not writable -- before any expensive work starts."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{option} {out} is an existing file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"{option} {out} cannot be created: {e.strerror or e}") from None
    check_writable_file(out / f".write-test-{os.getpid()}", option=option, remove=True)
    return out


def check_writable_file(path: Path | str, *, option: str = "--out", remove: bool = False) -> Path:
    """Check that the file ``path`` can be created (its folder exists or can be made, and
    is writable; ``path`` is not a folder). The probe file is removed again when it did
    not exist before. Raises :class:`UserError` naming ``path``."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{option} {path} is a folder; give a file name")
    existed = path.exists()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "ab"):
            pass
    except OSError as e:
        raise UserError(f"{option} {path} cannot be written: {e.strerror or e}") from None
    if remove or not existed:
        try:
            path.unlink()
        except OSError:
            pass
    return path


# ------------------------------------------------------------------ the run
class ResultsRun:
    """The durable record of one command's run in ``out`` (module docstring).

    Args:
        out: output folder (created and checked for writing).
        command: the command's name, e.g. ``"bench active"`` (stored in the header).
        config: everything that decides the rows' values (seeds, sizes, settings);
            hashed, and a resume is refused when it differs.
        resume: ``"never"`` (start afresh; old rows are discarded), ``"always"`` (continue
            the rows in ``out``; a missing log starts afresh) or ``"auto"`` (continue when
            ``out`` holds rows of the same configuration, else start afresh). ``True`` and
            ``False`` mean ``"always"`` and ``"never"``.
    """

    def __init__(self, out: Path | str, *, command: str, config: dict, resume="never"):
        if resume is True:
            resume = "always"
        elif resume is False or resume is None:
            resume = "never"
        if resume not in ("never", "always", "auto"):
            raise ValueError(f"resume must be 'never', 'always' or 'auto'; got {resume!r}")
        self.out = prepare_out_dir(out)
        self.command = command
        self.config = _clean(config)
        self.hash = config_hash(config)
        self.rows_path = self.out / ROWS_FILE
        self.results_path = self.out / RESULTS_FILE
        self._rows: dict[str, dict] = {}
        self.resumed = 0
        if resume != "never" and self.rows_path.exists():
            header, rows = _read_rows(self.rows_path)
            if header is None or header.get("config_hash") != self.hash or header.get("command") != command:
                if resume == "always":
                    raise UserError(
                        f"--resume: {self.rows_path} holds a run of another configuration "
                        f"({'unreadable header' if header is None else header.get('command')!r}, "
                        f"config {None if header is None else header.get('config_hash')} vs "
                        f"{self.hash}); use a new --out or drop --resume")
            else:
                self._rows = rows
                self.resumed = len(rows)
                self._rewrite_log()  # drops a torn last line
                return
        self._start_log()

    # -------------------------------------------------------------- rows
    def _header(self) -> dict:
        return {"header": True, "format": FORMAT_VERSION, "command": self.command,
                "config_hash": self.hash, "config": self.config}

    def _start_log(self) -> None:
        text = json.dumps(self._header(), default=_json_default) + "\n"
        atomic_write_text(self.rows_path, text)

    def _rewrite_log(self) -> None:
        lines = [json.dumps(self._header(), default=_json_default)]
        lines += [json.dumps({"key": k, "row": r}, default=_json_default) for k, r in self._rows.items()]
        atomic_write_text(self.rows_path, "\n".join(lines) + "\n")

    def done(self, key) -> bool:
        """Whether the row ``key`` is already recorded (e.g. by the run being resumed)."""
        return str(key) in self._rows

    def get(self, key):
        return self._rows.get(str(key))

    @property
    def rows(self) -> dict[str, dict]:
        """Recorded rows by key, in the order they were recorded."""
        return dict(self._rows)

    def add(self, key, row: dict) -> None:
        """Record a finished row (durably: appended, flushed and fsynced). Recording a
        key twice is an error, so a resumed run cannot duplicate rows."""
        key = str(key)
        if key in self._rows:
            raise ValueError(f"row {key!r} is already recorded")
        row = _clean(row)
        line = json.dumps({"key": key, "row": row}, default=_json_default, allow_nan=False)
        with open(self.rows_path, "a", encoding="utf-8") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        self._rows[key] = row

    # -------------------------------------------------------------- results
    def write(self, results: dict, *, complete: bool, done: int | None = None,
              total: int | None = None, **counts) -> Path:
        """Atomically (re)write ``OUT/results.json`` with ``results`` plus the markers
        ``"complete"`` and ``"progress"`` ({"done", "total", ...counts}); the config hash
        lets a reader match results to rows."""
        data = dict(results)
        data["complete"] = bool(complete)
        progress = {"done": len(self._rows) if done is None else int(done)}
        if total is not None:
            progress["total"] = int(total)
        progress.update(counts)
        data["progress"] = progress
        data["config_hash"] = self.hash
        return atomic_write_json(self.results_path, data)


def _read_rows(path: Path) -> tuple[dict | None, dict[str, dict]]:
    """Header and rows of a rows log; a line that does not parse ends the log (a torn
    last write of a killed process)."""
    header, rows = None, {}
    with open(path, encoding="utf-8", errors="replace") as fh:
        for i, line in enumerate(fh):
            try:
                obj = json.loads(line)
            except json.JSONDecodeError:
                break
            if i == 0:
                if not (isinstance(obj, dict) and obj.get("header")):
                    return None, {}
                header = obj
            elif isinstance(obj, dict) and "key" in obj:
                rows[str(obj["key"])] = obj.get("row")
    return header, rows


def read_rows(path) -> dict[str, dict]:
    """The rows (key -> row) of a rows log written by :class:`ResultsRun`, up to a torn
    last line; empty for a file without the header line."""
    return _read_rows(Path(path))[1]


def missing(keys: Iterable, run: ResultsRun) -> list:
    """The keys of ``keys`` that ``run`` has not recorded yet, in order."""
    return [k for k in keys if not run.done(k)]
