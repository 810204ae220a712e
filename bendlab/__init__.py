"""bendlab: the application layer (the ``bendlab`` CLI and the data service) composing the packages."""

from recordkit import package_version

__version__ = package_version()
