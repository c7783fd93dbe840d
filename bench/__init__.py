"""The bench application: CLI, procedure compiler, sequencer, station
assembly, clocks and the run store."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("imu-bench")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"
