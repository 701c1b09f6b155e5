"""adaptive-slam: learned controllers that tune LiDAR SLAM pipelines while they run."""

from importlib.metadata import PackageNotFoundError, version

try:  # one source of truth: the version in pyproject.toml, as installed
    __version__ = version("adaptive-slam")
except PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"
