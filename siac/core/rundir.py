"""The run directory: one training run's configuration, logs, summary, checkpoints and figure.

Layout::

    run_dir/
      config.yaml        everything needed to rerun
      evaluations.csv    env_steps,mean_return,std_return,n_episodes,wall_time_s
      progress.csv       one row per exploration round
      summary.json       sample complexity and totals
      learning_curve.png
      checkpoints/last.pt
      tensorboard/       (optional)
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

import yaml

from .errors import RunDirectoryError

EVALUATION_FIELDS = ["env_steps", "mean_return", "std_return", "n_episodes", "wall_time_s"]
#: Keys of config.yaml that may differ when a run is resumed (extending a run is allowed).
RESUMABLE_KEYS = {"total_steps", "progress", "tensorboard", "video"}


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class CsvLog:
    """Append-only CSV with a fixed header; rows past a resume point can be dropped."""

    def __init__(self, path: Path, fields: list[str]):
        self.path, self.fields = path, fields
        if not path.exists() or path.stat().st_size == 0:
            with path.open("w", newline="") as handle:
                csv.writer(handle).writerow(fields)
            return
        with path.open(newline="") as handle:
            header = next(csv.reader(handle), [])
        if header != fields:
            # A run resumed by a newer version logs other columns: rewrite the old rows under the new
            # header (columns that no longer exist are dropped, new ones are blank for old rows).
            self._rewrite(self.rows())

    def append(self, row: dict[str, Any]) -> None:
        with self.path.open("a", newline="") as handle:
            csv.DictWriter(handle, self.fields, extrasaction="ignore").writerow(row)

    def rows(self) -> list[dict[str, str]]:
        with self.path.open(newline="") as handle:
            return list(csv.DictReader(handle))

    def truncate_after(self, env_steps: int) -> None:
        """Drop rows logged after ``env_steps`` (work redone after resuming from a checkpoint)."""
        self._rewrite([r for r in self.rows() if int(float(r["env_steps"])) <= env_steps])

    def _rewrite(self, rows: list[dict[str, str]]) -> None:
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with tmp.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, self.fields, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self.path)


class RunDirectory:
    def __init__(self, path: str | Path):
        self.path = Path(path)

    @property
    def config_path(self) -> Path:
        return self.path / "config.yaml"

    @property
    def checkpoint_path(self) -> Path:
        return self.path / "checkpoints" / "last.pt"

    @property
    def summary_path(self) -> Path:
        return self.path / "summary.json"

    @property
    def curve_path(self) -> Path:
        return self.path / "learning_curve.png"

    def prepare(self, config: dict[str, Any]) -> bool:
        """Create the directory for ``config``; return True if it holds this same run to resume.

        A directory holding a different run is refused rather than overwritten.
        """
        if self.path.exists() and not self.path.is_dir():
            raise RunDirectoryError(f"--out {self.path} exists and is not a directory")
        if self.config_path.exists():
            try:
                existing = yaml.safe_load(self.config_path.read_text()) or {}
            except yaml.YAMLError as exc:
                raise RunDirectoryError(f"{self.config_path} is not valid YAML: {exc}") from exc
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
            self.write_config(config)
            return self.checkpoint_path.exists()
        if self.path.exists() and any(self.path.iterdir()):
            raise RunDirectoryError(f"{self.path} is not empty and holds no run; choose another --out")
        self.path.mkdir(parents=True, exist_ok=True)
        self.write_config(config)
        return False

    def write_config(self, config: dict[str, Any]) -> None:
        _atomic_write_text(self.config_path, yaml.safe_dump(config, sort_keys=False))

    def evaluations(self) -> CsvLog:
        return CsvLog(self.path / "evaluations.csv", EVALUATION_FIELDS)

    def progress(self, fields: list[str]) -> CsvLog:
        return CsvLog(self.path / "progress.csv", fields)

    def write_summary(self, summary: dict[str, Any]) -> None:
        _atomic_write_text(self.summary_path, json.dumps(summary, indent=2) + "\n")


_MISSING = object()


def _flatten(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, dict) and value:
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = list(value) if isinstance(value, tuple) else value
    return flat


def sample_complexity(rows: list[dict[str, Any]], target: float | None) -> int | None:
    """First evaluated env_steps whose mean return reaches ``target`` (None if never, or no target)."""
    if target is None:
        return None
    for row in rows:
        if float(row["mean_return"]) >= target:
            return int(float(row["env_steps"]))
    return None
