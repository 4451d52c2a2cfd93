"""Provenance of a run: the versions of what shaped its numbers and the git commit of the source tree."""

from __future__ import annotations

import platform
import re
import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import prefmorl_cli

_GIT_TIMEOUT_S = 2.0


def library_versions() -> dict[str, str | None]:
    """Versions of prefmorl, Python and the libraries that shape a run's numbers."""
    versions: dict[str, str | None] = {
        "prefmorl": prefmorl_cli.__version__,
        "python": platform.python_version(),
    }
    for package in ("numpy", "torch", "gymnasium", "pandas"):
        try:
            versions[package] = version(package)
        except PackageNotFoundError:
            versions[package] = None
    return versions


def compute_kernels() -> dict[str, str | None]:
    """The matrix kernels this process runs: OpenBLAS's (NumPy's) core type and torch's CPU capability.

    Kernels for different instruction sets round differently, so a run reproduces bit for bit only
    where these are the same (docs/runs.md); `OPENBLAS_CORETYPE` fixes OpenBLAS's choice.
    """
    import torch
    from threadpoolctl import threadpool_info

    openblas = [i.get("architecture") for i in threadpool_info() if i.get("internal_api") == "openblas"]
    return {
        "openblas": openblas[0] if openblas else None,
        "torch_cpu": str(torch.backends.cpu.get_cpu_capability()),
    }


def git_commit() -> str | None:
    """HEAD of the git checkout that holds this package's source, or None (not a checkout, no git)."""
    source = Path(prefmorl_cli.__file__).resolve().parent
    tracked = _git(source, "ls-files", "--error-unmatch", "__init__.py")
    if tracked is None:  # e.g. installed into a venv that happens to sit inside a checkout
        return None
    commit = _git(source, "rev-parse", "HEAD")
    return commit if commit and re.fullmatch(r"[0-9a-f]{40,64}", commit) else None


def _git(cwd: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(
            ["git", *args], cwd=cwd, capture_output=True, text=True, timeout=_GIT_TIMEOUT_S, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None
