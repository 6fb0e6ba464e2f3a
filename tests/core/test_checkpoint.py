"""The checkpoint document's format and version: written with every checkpoint, checked and upgraded on load."""

from __future__ import annotations

import pytest
import torch

from siac.core import checkpoint
from siac.core.checkpoint import FORMAT, FORMAT_VERSION, load_checkpoint, save_checkpoint
from siac.core.errors import CheckpointError


def write_document(path, **document):
    torch.save(document, path)
    return path


def test_a_checkpoint_records_its_format_and_version(tmp_path):
    path = save_checkpoint({"algo": "siac", "x": torch.ones(2)}, tmp_path / "c.pt")
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == FORMAT and raw["format_version"] == FORMAT_VERSION == 2
    loaded = load_checkpoint(path, algo="siac")
    assert torch.equal(loaded["x"], torch.ones(2)) and loaded["format_version"] == FORMAT_VERSION


def test_a_checkpoint_of_a_newer_or_no_version_is_refused_by_name(tmp_path):
    newer = write_document(tmp_path / "n.pt", format=FORMAT, format_version=FORMAT_VERSION + 1, algo="siac")
    with pytest.raises(CheckpointError, match=f"version {FORMAT_VERSION + 1}, written by a newer version"):
        load_checkpoint(newer)
    unversioned = write_document(tmp_path / "u.pt", format=FORMAT, algo="siac")
    with pytest.raises(CheckpointError, match="no valid checkpoint format version"):
        load_checkpoint(unversioned)


def test_an_older_version_is_upgraded_step_by_step_or_refused_by_name(tmp_path, monkeypatch):
    # As if the layout had changed twice since version 1: a version-1 file goes through both steps.
    monkeypatch.setattr(checkpoint, "FORMAT_VERSION", 3)
    monkeypatch.setattr(checkpoint, "UPGRADES", {
        1: lambda d: {**{k: v for k, v in d.items() if k != "old"}, "renamed": d["old"]},
        2: lambda d: {**d, "added": d["renamed"] + 1},
    })
    old = write_document(tmp_path / "o.pt", format=FORMAT, format_version=1, algo="siac", old=41)
    loaded = load_checkpoint(old, algo="siac")
    assert loaded["format_version"] == 3 and loaded["renamed"] == 41 and loaded["added"] == 42
    assert "old" not in loaded
    monkeypatch.setattr(checkpoint, "UPGRADES", {2: lambda d: d})  # the step from 1 has been dropped
    with pytest.raises(CheckpointError, match=r"version 1, which this version no longer reads \(it reads versions "
                                              r"2 to 3\)"):
        load_checkpoint(old)
