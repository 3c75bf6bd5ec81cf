"""The package version, read from the installed distribution: ``pyproject.toml`` is its one source."""

from importlib.metadata import PackageNotFoundError, version

__all__ = ["__version__"]

try:
    __version__ = version("pam-gym")
except PackageNotFoundError:  # a source tree on sys.path that was never installed
    __version__ = "unknown"
