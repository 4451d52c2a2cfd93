"""Shared by the CLI contract tests: a run that trains in about a second, and a snapshot of a folder."""

from __future__ import annotations

from pathlib import Path

#: A run that trains in about a second: 4 envs x 100 steps, two evaluations of two episodes.
TINY = [
    "--steps", "400", "--num-envs", "4", "--eval-every", "200", "--eval-episodes", "2",
    "--learning-starts", "64", "--batch-size", "32", "--buffer-size", "1000", "--hidden", "8",
    "--w-hidden", "8", "--w-episodes-per-round", "2", "--w-updates-per-round", "1",
    "--checkpoint-every", "200",
]  # fmt: skip


def snapshot(folder: Path) -> dict[str, int]:
    """Every path under `folder` (the folder itself included) with its modification time."""
    if not folder.exists() and not folder.is_symlink():
        return {}
    paths = [folder, *folder.rglob("*")] if folder.is_dir() else [folder]
    return {str(p): p.lstat().st_mtime_ns for p in paths}
