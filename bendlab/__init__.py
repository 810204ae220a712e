"""bendlab: the application layer (the ``bendlab`` CLI and the data service) composing the packages."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bendlab")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+source"
