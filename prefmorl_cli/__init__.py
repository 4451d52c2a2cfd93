"""prefmorl: preference multi-objective reinforcement learning for single-objective tasks."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("prefmorl")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"
