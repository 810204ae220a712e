"""The dataset layer's errors, in one module so that :mod:`dataset.record` and :mod:`dataset.store` share them."""

from __future__ import annotations


class CampaignError(ValueError):
    """A campaign path that cannot be used (missing, not a campaign, locked by another writer)."""


class DamagedFileError(CampaignError):
    """A file of a campaign that cannot be read, fails its checksums or no longer matches the index.

    The message starts with the file's name (``S02.1.h5: cannot be read (...)``), never a raw HDF5 error
    about the campaign.  ``file`` is that name and ``reason`` the rest.
    """

    def __init__(self, file: str, reason: str):
        super().__init__(f"{file}: {reason}")
        self.file = file
        self.reason = reason
