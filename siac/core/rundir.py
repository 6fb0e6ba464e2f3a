"""The run directory: one training run's configuration, logs, summary, checkpoints and figure, and the only
code that reads or writes those files.

Layout (run-directory format version 3)::

    run_dir/
      format.json        {"format": "siac-run-directory", "format_version": 3}
      config.yaml        everything needed to rerun
      evaluations.csv    env_steps,mean_return,std_return,n_episodes,wall_time_s,episode_returns
      progress.csv       one row per round; its columns are the algorithm's PROGRESS_FIELDS
      summary.json       sample complexity and totals, written when a session ends
      learning_curve.png
      checkpoints/
        last.pt          the newest checkpoint
        last.pt.sha256   its SHA-256
        last.1.pt, last.1.pt.sha256, last.2.pt, ...   the ones before it (config.yaml's keep_checkpoints, 3)
      tensorboard/       (optional)

``episode_returns`` is the return of each evaluation episode in seed order, separated by spaces (written
with ``repr``, so it reads back exactly), so an evaluation can be re-scored later. Format version 1, the
directories written before the format was versioned (those under ``benchmarks/results/``), has no
``format.json`` and no ``episode_returns`` column; its evaluations read with ``episode_returns`` None, and a
version-1 run resumed by this version is carried over to the current version (old rows keep a blank cell).
Version 2 kept one checkpoint, ``checkpoints/last.pt``, without a digest; it is read unchecked, and the
directory carried over when its run resumes. Code of version 2 would replace last.pt without its digest, so
it refuses a version-3 directory by name.

Faults: every file is replaced through a temporary file (removed if the write fails; what a killed write left
is removed by :meth:`RunDirectory.prepare`), a write that fails for want of space or permission raises
:class:`~siac.core.errors.StorageError` naming the file and the cause, and a resumed log drops what a killed
append left of its last row. :meth:`RunDirectory.read_checkpoint` passes over a checkpoint that is missing,
truncated or differs from its digest for the one before it.

Writing: a :class:`~siac.core.session.TrainingSession` appends rows through :meth:`RunDirectory.evaluations`
and :meth:`RunDirectory.progress`, whose :class:`CsvLog` refuses a row carrying a column outside the file's
schema (:class:`~siac.core.errors.SchemaError`). Reading: :meth:`RunDirectory.load` gives a
:class:`RunRecord` (status, config, summary, evaluations, progress), which summaries, comparisons and
figures read; :func:`read_evaluations` is the one parser of an evaluations CSV.

Status (:class:`RunStatus`): *missing* where there is neither config.yaml nor summary.json; *finished*
where summary.json records the step of the last evaluation, no logged round lies beyond it, and its
samplings reach config.yaml's ``total_steps``; otherwise *in progress* (config and logs but no summary, or
a summary that the logs or the budget have overtaken). So a summary.json cannot pass for final once a
finished run is extended with a larger ``--total-steps``: the rewritten config.yaml's budget exceeds it
from the moment training resumes, and so do the logs once it has logged anything.
"""

from __future__ import annotations

import csv
import enum
import json
import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from . import faults
from .checkpoint import digest_path, load_checkpoint
from .errors import (
    CheckpointError,
    CorruptCheckpointError,
    RunDirectoryError,
    RunFormatError,
    SchemaError,
    StorageError,
    describe_os_error,
    writing,
    yaml_problem,
)

RUN_FORMAT = "siac-run-directory"
RUN_FORMAT_VERSION = 3
"""Version of the run-directory layout this code writes; it reads this one and every older one."""
LEGACY_FORMAT_VERSION = 1
"""The version of a run directory without ``format.json``."""

EVALUATION_FIELDS = ["env_steps", "mean_return", "std_return", "n_episodes", "wall_time_s", "episode_returns"]
#: The columns every evaluations.csv has, format version 1 included.
EVALUATION_SCALARS = EVALUATION_FIELDS[:5]
_INT_COLUMNS = {"env_steps", "n_episodes"}
#: Keys of config.yaml that may differ when a run is resumed (extending a run is allowed).
RESUMABLE_KEYS = {"total_steps", "progress", "tensorboard", "threads", "video", "keep_checkpoints"}
#: How many checkpoints a run directory keeps where its config.yaml does not say (``keep_checkpoints``).
DEFAULT_KEEP_CHECKPOINTS = 3
#: The run directory's files that are written through a temporary file (:func:`_temporary`).
_REPLACED_FILES = ("config.yaml", "format.json", "summary.json", "evaluations.csv", "progress.csv")
#: A run's record: every file of its directory but the checkpoints and TensorBoard's logs. This is what is
#: kept of a finished run (:meth:`RunDirectory.copy_record`), committed beside a report and read by it.
RECORD_FILES = (*_REPLACED_FILES, "learning_curve.png")


def _temporary(path: Path) -> Path:
    """The temporary file a write of ``path`` goes through (a killed write may leave it behind)."""
    return path.with_name(f".{path.name}.tmp")


def _atomic_write(path: Path, fill: Callable[[Path], object]) -> None:
    """Replace ``path`` whole by what ``fill`` writes to its temporary file (removed if that fails)."""
    tmp = _temporary(path)
    with writing(path, "; its previous version is kept" if path.exists() else ""):
        try:
            fill(tmp)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise


def _atomic_write_text(path: Path, text: str) -> None:
    _atomic_write(path, lambda tmp: tmp.write_text(text))


def _complete_length(data: bytes) -> int:
    """The length of ``data`` up to the end of its last complete line: what a killed or failed append left of
    its row is dropped."""
    return data.rfind(b"\n") + 1


def _cell(value: Any) -> Any:
    """A value as the csv module should write it: a list or array of numbers as its exact floats separated
    by spaces, anything else as it is (None becomes a blank cell)."""
    if isinstance(value, (list, tuple, np.ndarray)):
        return " ".join(repr(float(v)) for v in np.asarray(value, dtype=np.float64).ravel())
    return value


class CsvLog:
    """Append-only CSV with a fixed header, its schema; rows past a resume point can be dropped.

    A row may leave columns out (their cells stay blank) but may not carry one the header lacks: that
    raises :class:`SchemaError` instead of dropping the value.
    """

    def __init__(self, path: Path, fields: list[str]):
        if "env_steps" not in fields or len(set(fields)) != len(fields):
            raise ValueError(f"a log's columns must be distinct and include env_steps, got {fields}")
        self.path, self.fields = path, list(fields)
        self._known = set(fields)
        with writing(path):
            if path.exists():
                data = path.read_bytes()
                if _complete_length(data) < len(data):
                    os.truncate(path, _complete_length(data))
            if not path.exists() or path.stat().st_size == 0:
                with path.open("w", newline="") as handle:
                    csv.writer(handle).writerow(fields)
                return
        with path.open(newline="") as handle:
            header = next(csv.reader(handle), [])
        if header != self.fields:
            # A run resumed by a newer version logs other columns: rewrite the old rows under the new
            # header (columns that no longer exist are dropped, new ones are blank for old rows).
            self._rewrite(self.rows())

    def append(self, row: dict[str, Any]) -> None:
        unknown = [key for key in row if key not in self._known]
        if unknown:
            raise SchemaError(f"{self.path.name} has no column(s) {', '.join(map(repr, unknown))}; its columns are "
                              f"{', '.join(self.fields)}")
        with writing(self.path, "; a part of the row may be left, which a resumed run drops"), \
                self.path.open("a", newline="") as handle:
            csv.writer(handle).writerow([_cell(row.get(field)) for field in self.fields])

    def rows(self) -> list[dict[str, str]]:
        """The rows as written (strings; blank cells empty). Readers use :meth:`RunDirectory.load`."""
        with self.path.open(newline="") as handle:
            return list(csv.DictReader(handle))

    def truncate(self, env_steps: int, rows: int | None = None) -> int:
        """Keep what the checkpoint being resumed had logged: of the rows at or before ``env_steps``, the
        first ``rows`` (all where the count is not known); drop the others, work about to be redone. Returns
        the number of rows kept."""
        kept = [r for r in self.rows() if int(float(r["env_steps"])) <= env_steps][:rows]
        self._rewrite(kept)
        return len(kept)

    def _rewrite(self, rows: list[dict[str, str]]) -> None:
        tmp = _temporary(self.path)
        with writing(self.path, "; its previous version is kept"):
            try:
                with tmp.open("w", newline="") as handle:
                    writer = csv.writer(handle)
                    writer.writerow(self.fields)
                    writer.writerows([row.get(field) for field in self.fields] for row in rows)
                os.replace(tmp, self.path)
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise


@dataclass(frozen=True, eq=False)
class Evaluations:
    """A run's evaluations, one entry per evaluation in logged order.

    ``env_steps`` and ``n_episodes`` are int64, the other arrays float64. ``episode_returns[i]`` holds the
    ``n_episodes[i]`` returns of evaluation ``i`` in seed order, or None where they were not recorded
    (format version 1). ``source`` names where they were read from, for messages.
    """

    env_steps: np.ndarray
    mean_return: np.ndarray
    std_return: np.ndarray
    n_episodes: np.ndarray
    wall_time_s: np.ndarray
    episode_returns: tuple[np.ndarray | None, ...]
    source: str

    @classmethod
    def empty(cls, source: str) -> Evaluations:
        return cls(*(np.zeros(0, dtype=np.int64 if c in _INT_COLUMNS else np.float64) for c in EVALUATION_SCALARS),
                   episode_returns=(), source=source)

    def __len__(self) -> int:
        return int(self.env_steps.size)

    def rows(self) -> list[dict[str, float]]:
        """Each evaluation's scalar columns as floats: the rows a session keeps (and checkpoints)."""
        return [{c: float(getattr(self, c)[i]) for c in EVALUATION_SCALARS} for i in range(len(self))]

    def curve(self) -> tuple[np.ndarray, np.ndarray]:
        """(env_steps, mean_return) in step order; an error if there are no evaluations."""
        if not len(self):
            raise ValueError(f"{self.source}: no evaluations to plot")
        order = np.argsort(self.env_steps, kind="stable")
        return self.env_steps[order], self.mean_return[order]


def _read_table(path: Path) -> tuple[list[str] | None, list[tuple[int, list[str]]]]:
    """A CSV's header (None for an empty file) and its non-blank rows with their line numbers."""
    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        rows = [(reader.line_num, row) for row in reader if any(cell.strip() for cell in row)]
    return (None if header is None else [h.strip() for h in header]), rows


def read_evaluations(path: str | Path) -> Evaluations:
    """Read an evaluations CSV (a run directory's, of any format version, or one on its own).

    Raises:
        RunFormatError (a ValueError): the file is empty, its header lacks a column of
            :data:`EVALUATION_SCALARS` or has one outside :data:`EVALUATION_FIELDS`, or a row is malformed
            (its episode returns included, which must number ``n_episodes``).
    """
    path = Path(path)
    header, rows = _read_table(path)
    if header is None:
        raise RunFormatError(f"{path}: empty file, expected header {','.join(EVALUATION_FIELDS)}")
    missing = [c for c in EVALUATION_SCALARS if c not in header]
    if missing:
        raise RunFormatError(f"{path}: not an evaluation CSV: header {','.join(header)!r} lacks column(s) "
                             f"{', '.join(missing)}; expected {','.join(EVALUATION_FIELDS)}")
    unknown = [c for c in header if c not in EVALUATION_FIELDS]
    if unknown or len(set(header)) != len(header):
        raise RunFormatError(f"{path}: header {','.join(header)!r} has column(s) outside the evaluation schema "
                             f"{','.join(EVALUATION_FIELDS)} or repeats one")
    index = {c: header.index(c) for c in header}
    values: dict[str, list[float]] = {c: [] for c in EVALUATION_SCALARS}
    per_episode: list[np.ndarray | None] = []
    for lineno, row in rows:
        try:
            scalars = {c: float(row[index[c]]) for c in EVALUATION_SCALARS}
            cell = row[index["episode_returns"]].strip() if "episode_returns" in index else ""
            returns = np.asarray([float(v) for v in cell.split()], dtype=np.float64) if cell else None
        except (IndexError, ValueError) as exc:
            raise RunFormatError(f"{path}:{lineno}: malformed row {row!r}: {exc}") from exc
        if returns is not None and returns.size != scalars["n_episodes"]:
            raise RunFormatError(f"{path}:{lineno}: {returns.size} episode returns for n_episodes = "
                                 f"{scalars['n_episodes']:g}")
        for c, v in scalars.items():
            values[c].append(v)
        per_episode.append(returns)
    arrays = {c: np.asarray(v, dtype=np.int64 if c in _INT_COLUMNS else np.float64) for c, v in values.items()}
    return Evaluations(**arrays, episode_returns=tuple(per_episode), source=str(path))


def _read_progress(path: Path) -> list[dict[str, float | None]]:
    """progress.csv's rows under its own header (the columns its algorithm logged), each value a float or
    None for a blank cell."""
    header, rows = _read_table(path)
    if header is None or "env_steps" not in header:
        raise RunFormatError(f"{path}: not a progress CSV (no env_steps column)")
    parsed = []
    for lineno, row in rows:
        if len(row) > len(header):
            raise RunFormatError(f"{path}:{lineno}: {len(row)} cells under a header of {len(header)}")
        try:
            parsed.append({c: float(v) if v.strip() else None
                           for c, v in zip(header, row + [""] * (len(header) - len(row)), strict=True)})
        except ValueError as exc:
            raise RunFormatError(f"{path}:{lineno}: malformed row {row!r}: {exc}") from exc
    return parsed


class RunStatus(enum.Enum):
    FINISHED = "finished"
    IN_PROGRESS = "in progress"
    MISSING = "missing"


@dataclass(frozen=True, eq=False)
class RunRecord:
    """Everything a run directory holds for summaries, comparisons and figures (see :meth:`RunDirectory.load`).

    ``config`` and ``summary`` are None where their file is absent (``summary`` is summary.json as written,
    stale or not), ``progress`` where there is no progress.csv.
    """

    path: Path
    status: RunStatus
    format_version: int | None
    config: dict[str, Any] | None
    summary: dict[str, Any] | None
    evaluations: Evaluations
    progress: list[dict[str, float | None]] | None

    @property
    def results(self) -> dict[str, Any]:
        """summary.json of a finished run; for a run in progress the same fields from its config.yaml (or its
        stale summary) and its evaluations so far.

        Raises:
            RunDirectoryError: no run there, or a run in progress that has no evaluation yet.
        """
        if self.status is RunStatus.MISSING:
            raise RunDirectoryError(f"{self.path} is not a run directory (no config.yaml or summary.json)")
        if self.status is RunStatus.FINISHED:
            return dict(self.summary)
        if not len(self.evaluations):
            raise RunDirectoryError(f"{self.path} has no evaluations yet")
        identity = self.config if self.config is not None else self.summary
        try:
            target = identity["target_return"]
            results = {"env_id": identity["env_id"], "algo": identity["algo"], "seed": identity["seed"],
                       "target_return": target}
        except (KeyError, TypeError) as exc:
            raise RunFormatError(f"{self.path}: config.yaml lacks {exc}") from exc
        rows = self.evaluations.rows()
        returns = [r["mean_return"] for r in rows]
        return {**results, "sample_complexity": sample_complexity(rows, target),
                "total_env_steps": int(rows[-1]["env_steps"]), "final_mean_return": returns[-1],
                "best_mean_return": max(returns), "wall_time_s": rows[-1]["wall_time_s"]}


def run_status(config: dict[str, Any] | None, summary: dict[str, Any] | None, evaluations: Evaluations,
               progress: list[dict[str, float | None]] | None) -> RunStatus:
    """The status of a run with these contents (see the module's docstring)."""
    if config is None and summary is None:
        return RunStatus.MISSING
    if summary is None or not len(evaluations):
        return RunStatus.IN_PROGRESS
    steps = summary.get("total_env_steps")
    budget = (config or {}).get("total_steps")
    last_round = max((r["env_steps"] for r in progress or () if r.get("env_steps") is not None), default=None)
    finished = (isinstance(steps, int) and steps == int(evaluations.env_steps.max())
                and (last_round is None or last_round <= steps)
                and (not isinstance(budget, int) or steps >= budget))
    return RunStatus.FINISHED if finished else RunStatus.IN_PROGRESS


@dataclass(frozen=True)
class LoadedCheckpoint:
    """The checkpoint a run resumes from: its document, its file, and why each newer one was passed over."""

    state: dict[str, Any]
    path: Path
    passed_over: tuple[str, ...] = ()

    def notice(self) -> str | None:
        """One line for the user where a newer checkpoint was passed over (None where none was)."""
        if not self.passed_over:
            return None
        return f"warning: {'; '.join(self.passed_over)}; using the previous checkpoint {self.path}"


def commits_of(summary: dict[str, Any] | None) -> list[str]:
    """The commits a summary.json records its run ran under, oldest first: its ``commits``, or for a summary
    written before they were recorded its one ``commit`` (the last session's); none where it has neither."""
    if not summary:
        return []
    commits = summary.get("commits")
    if isinstance(commits, list) and all(isinstance(c, str) for c in commits):
        return list(commits)
    commit = summary.get("commit")
    return [commit] if isinstance(commit, str) else []


class RunDirectory:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.keep_checkpoints = DEFAULT_KEEP_CHECKPOINTS

    @property
    def config_path(self) -> Path:
        return self.path / "config.yaml"

    @property
    def checkpoint_path(self) -> Path:
        """The newest checkpoint."""
        return self.checkpoint_paths()[0]

    def checkpoint_paths(self) -> list[Path]:
        """Where the checkpoints kept lie, newest first: last.pt, last.1.pt, ... (whether they exist or not;
        more than ``keep_checkpoints`` where an earlier run kept more)."""
        directory = self.path / "checkpoints"
        numbers = (p.name.removeprefix("last.").removesuffix(".pt") for p in directory.glob("last.*.pt"))
        older = [int(n) for n in numbers if n.isdigit()]
        count = max(self.keep_checkpoints, max(older, default=0) + 1)
        return [directory / "last.pt"] + [directory / f"last.{i}.pt" for i in range(1, count)]

    @property
    def _incoming_checkpoint_path(self) -> Path:
        return self.path / "checkpoints" / "incoming.pt"

    @property
    def summary_path(self) -> Path:
        return self.path / "summary.json"

    @property
    def curve_path(self) -> Path:
        return self.path / "learning_curve.png"

    @property
    def tensorboard_path(self) -> Path:
        return self.path / "tensorboard"

    @property
    def format_path(self) -> Path:
        return self.path / "format.json"

    @property
    def _evaluations_path(self) -> Path:
        return self.path / "evaluations.csv"

    @property
    def _progress_path(self) -> Path:
        return self.path / "progress.csv"

    # -- writing ------------------------------------------------------------------------------------
    def resumes(self, config: dict[str, Any]) -> bool:
        """True if the directory holds a checkpoint of the run of ``config`` to resume, False if it holds no
        run; writes nothing.

        A directory holding a different run, or written by a newer version, is refused (RunDirectoryError).
        What a killed or failed write left behind (temporary files, a checkpoint not yet put in place) does not
        count: a directory holding only that holds no run.
        """
        if self.path.exists() and not self.path.is_dir():
            raise RunDirectoryError(f"--out {self.path} exists and is not a directory")
        if self.config_path.exists():
            self.format_version()  # refuses a directory of a newer format
            existing = self.read_config() or {}
            old_flat, new_flat = _flatten(existing), _flatten(config)
            # Options added by a later version are absent from an older run's config.yaml: they take
            # their defaults, which keep the older behaviour, so they do not make it another run.
            differing = sorted(
                key for key in old_flat
                if key.split(".")[0] not in RESUMABLE_KEYS and old_flat[key] != new_flat.get(key, _MISSING)
            )
            if differing:
                raise RunDirectoryError(
                    f"{self.path} already holds a different run (differs in: {', '.join(differing)}); "
                    "choose another --out or remove it"
                )
            return any(path.is_file() for path in self.checkpoint_paths())
        leftovers = set(self._leftovers())
        if self.path.exists() and any(path not in leftovers for path in self.path.iterdir()):
            raise RunDirectoryError(f"{self.path} is not empty and holds no run; choose another --out")
        return False

    def prepare(self, config: dict[str, Any]) -> bool:
        """Create the directory for ``config`` (or take over the same run, :meth:`resumes`) and write its
        config.yaml; return True if it holds a checkpoint of this run to resume. What killed or failed writes
        left behind is removed first. ``config``'s ``keep_checkpoints`` (default
        :data:`DEFAULT_KEEP_CHECKPOINTS`) sets how many checkpoints :meth:`write_checkpoint` keeps."""
        resumable = self.resumes(config)
        self.keep_checkpoints = int(config.get("keep_checkpoints") or DEFAULT_KEEP_CHECKPOINTS)
        with writing(self.path):
            for path in self._leftovers():
                path.unlink()
            self.path.mkdir(parents=True, exist_ok=True)
        self.write_config(config)
        self._write_format()
        return resumable

    def _leftovers(self) -> list[Path]:
        """The temporary files of writes that were killed, and a checkpoint not yet put in place."""
        checkpoints, incoming = self.path / "checkpoints", self._incoming_checkpoint_path
        candidates = [_temporary(self.path / name) for name in _REPLACED_FILES] + [incoming, digest_path(incoming)]
        return [path for path in candidates if path.is_file()] + sorted(checkpoints.glob(".*.tmp"))

    def write_config(self, config: dict[str, Any]) -> None:
        _atomic_write_text(self.config_path, yaml.safe_dump(config, sort_keys=False))

    def _write_format(self) -> None:
        _atomic_write_text(self.format_path,
                           json.dumps({"format": RUN_FORMAT, "format_version": RUN_FORMAT_VERSION}) + "\n")

    def evaluations(self) -> CsvLog:
        """The appender of evaluations.csv (a row's ``episode_returns`` may be a list or an array)."""
        return CsvLog(self._evaluations_path, EVALUATION_FIELDS)

    def progress(self, fields: list[str]) -> CsvLog:
        """The appender of progress.csv, whose schema is the algorithm's ``fields``."""
        return CsvLog(self._progress_path, fields)

    def write_summary(self, summary: dict[str, Any]) -> None:
        _atomic_write_text(self.summary_path, json.dumps(summary, indent=2) + "\n")

    def write_checkpoint(self, save: Callable[[Path], Path]) -> Path:
        """Make a new newest checkpoint with ``save(path)`` (which writes a checkpoint and its digest, as
        :func:`~siac.core.checkpoint.save_checkpoint` does), keeping the ``keep_checkpoints`` newest.

        The new file is written beside the others first and put in place only once it is complete: the older
        ones move down one place each (the oldest kept is replaced; a place left empty by a kill is filled
        instead), then the new one becomes last.pt. A kill at any moment leaves every file complete, each with
        its own digest or none; at worst last.pt is missing until the new one is in place, and a resume then
        uses last.1.pt, the newest complete one.

        Raises:
            StorageError: The checkpoint could not be written (disk full, read-only, no permission); the
                checkpoints there are kept as they were.
        """
        newest = self.checkpoint_path
        kept = f"; the previous checkpoint {newest} is kept" if newest.is_file() else ""
        try:
            save(self._incoming_checkpoint_path)
        except StorageError as exc:
            cause = exc.__cause__ if isinstance(exc.__cause__, OSError) else exc
            raise StorageError(f"cannot write checkpoint {newest}: {describe_os_error(cause)}{kept}") from exc
        positions = self.checkpoint_paths()
        places = positions[:self.keep_checkpoints]
        # Those before the first empty place move down one (the oldest kept is replaced where there is none).
        hole = next((i for i, path in enumerate(places) if not path.is_file()), len(places) - 1)
        with writing(newest, kept):
            for path in positions[self.keep_checkpoints:]:
                _remove_checkpoint(path)
            for i in range(hole, 0, -1):
                _move_checkpoint(places[i - 1], places[i])
            faults.point("rotate")
            _move_checkpoint(self._incoming_checkpoint_path, newest)
        return newest

    # -- reading ------------------------------------------------------------------------------------
    def format_version(self) -> int | None:
        """The directory's format version: None where there is no run, 1 for a run without format.json.

        Raises:
            RunFormatError: format.json is malformed or names a version newer than this code reads.
        """
        if not self.format_path.is_file():
            has_run = self.config_path.is_file() or self.summary_path.is_file()
            return LEGACY_FORMAT_VERSION if has_run else None
        try:
            document = json.loads(self.format_path.read_text())
            kind, version = document["format"], document["format_version"]
        except (ValueError, KeyError, TypeError) as exc:
            raise RunFormatError(f"{self.format_path} is not a run-directory format file: {exc}") from exc
        if kind != RUN_FORMAT or not isinstance(version, int) or version < LEGACY_FORMAT_VERSION:
            raise RunFormatError(f"{self.format_path} names format {kind!r} version {version!r}, not a "
                                 f"{RUN_FORMAT} version")
        if version > RUN_FORMAT_VERSION:
            raise RunFormatError(f"{self.path} has run-directory format version {version}, written by a newer "
                                 f"version of siac; this version reads versions up to {RUN_FORMAT_VERSION}")
        return version

    def read_config(self) -> dict[str, Any] | None:
        if not self.config_path.is_file():
            return None
        try:
            config = yaml.safe_load(self.config_path.read_text())
        except yaml.YAMLError as exc:
            raise RunFormatError(f"{self.config_path} is not valid YAML: {yaml_problem(exc)}") from exc
        if config is None:
            return {}
        if not isinstance(config, dict):
            raise RunFormatError(f"{self.config_path} holds a YAML {type(config).__name__}, not the mapping of a "
                                 "run's configuration")
        return config

    def read_checkpoint(self, algo: str | None = None) -> LoadedCheckpoint:
        """The newest intact checkpoint: one that is missing, truncated or differs from its digest is passed
        over (and named) for the one before it.

        Raises:
            CheckpointError: None is intact (each is named with what is wrong with it), or the newest intact one
                is not a checkpoint of ``algo`` or of a format version this code reads.
        """
        passed_over: list[str] = []
        loaded = next(self._intact_checkpoints(algo, passed_over), None)
        if loaded is None:
            raise CheckpointError(f"{self.path} has no intact checkpoint: {'; '.join(passed_over)}")
        return loaded

    def kept_checkpoint(self, algo: str | None, accept: Callable[[dict[str, Any]], bool]) -> LoadedCheckpoint | None:
        """The newest intact checkpoint whose state ``accept`` takes (None where none of those kept is)."""
        return next((c for c in self._intact_checkpoints(algo, []) if accept(c.state)), None)

    def _intact_checkpoints(self, algo: str | None, passed_over: list[str]) -> Iterator[LoadedCheckpoint]:
        """The intact checkpoints, newest first; what is wrong with each damaged one goes to ``passed_over``."""
        for path in self.checkpoint_paths():
            try:
                state = load_checkpoint(path, algo=algo)
            except CorruptCheckpointError as exc:
                passed_over.append(str(exc))
                continue
            yield LoadedCheckpoint(state, path, tuple(passed_over))

    def read_summary(self) -> dict[str, Any] | None:
        """summary.json as written (stale or not: :meth:`status` says whether it is final)."""
        if not self.summary_path.is_file():
            return None
        try:
            summary = json.loads(self.summary_path.read_text())
        except ValueError as exc:
            raise RunFormatError(f"{self.summary_path} is not valid JSON: {exc}") from exc
        if not isinstance(summary, dict):
            raise RunFormatError(f"{self.summary_path} does not hold a JSON object")
        return summary

    def read_evaluations(self) -> Evaluations:
        """The evaluations so far (none where evaluations.csv does not exist yet)."""
        if not self._evaluations_path.is_file():
            return Evaluations.empty(str(self._evaluations_path))
        return read_evaluations(self._evaluations_path)

    def read_progress(self) -> list[dict[str, float | None]] | None:
        """progress.csv's rows (floats, None for blank cells), or None where there is no progress.csv."""
        if not self._progress_path.is_file():
            return None
        return _read_progress(self._progress_path)

    def load(self) -> RunRecord:
        """Read the whole directory once: status, format version, config, summary, evaluations, progress."""
        version = self.format_version()
        config, summary = self.read_config(), self.read_summary()
        evaluations, progress = self.read_evaluations(), self.read_progress()
        return RunRecord(self.path, run_status(config, summary, evaluations, progress), version, config, summary,
                         evaluations, progress)

    def status(self) -> RunStatus:
        return self.load().status

    def copy_record(self, destination: str | Path) -> list[Path]:
        """Copy this run's record (:data:`RECORD_FILES`, no checkpoint) into ``destination``, created where
        needed, each file replaced whole; the files written. A directory holding the record of a finished
        run reads as finished there too (:meth:`load`), so training it again only reopens it."""
        destination = Path(destination)
        with writing(destination):
            destination.mkdir(parents=True, exist_ok=True)
        written = []
        for name in RECORD_FILES:
            source = self.path / name
            if not source.is_file():
                continue
            target = destination / name
            _atomic_write(target, lambda tmp, source=source: shutil.copyfile(source, tmp))
            written.append(target)
        return written


_MISSING = object()


def _remove_checkpoint(path: Path) -> None:
    digest_path(path).unlink(missing_ok=True)
    path.unlink(missing_ok=True)


def _move_checkpoint(source: Path, target: Path) -> None:
    """Move a checkpoint and its digest; at no moment does a digest lie beside bytes it does not describe."""
    digest_path(target).unlink(missing_ok=True)
    os.replace(source, target)
    if digest_path(source).is_file():
        os.replace(digest_path(source), digest_path(target))


def _flatten(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, dict) and value:
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = list(value) if isinstance(value, tuple) else value
    return flat


def run_directories(root: str | Path) -> list[Path]:
    """Every run directory at or below ``root`` (a directory holding a run's configuration), in path order."""
    return sorted(path.parent for path in Path(root).rglob(RunDirectory(".").config_path.name))


def sample_complexity(rows: list[dict[str, Any]], target: float | None) -> int | None:
    """First evaluated env_steps whose mean return reaches ``target`` (None if never, or no target)."""
    if target is None:
        return None
    for row in rows:
        if float(row["mean_return"]) >= target:
            return int(float(row["env_steps"]))
    return None
