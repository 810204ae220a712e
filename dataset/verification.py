"""Verifications of printed parts (``bendlab verify --campaign``), kept with the campaign they were
designed from.

They live in the campaign's metadata under ``verifications`` (a list, newest last), written through
:class:`dataset.store.CampaignWriter` like every other change: atomically, under the campaign's lock, with
the index rebuilt, so a kill while storing one loses at most that one.
"""

from __future__ import annotations

import json
from pathlib import Path

from recordkit import json_safe, utc_now

from dataset.store import CampaignWriter, load_metadata


def store_verification(path: str | Path, record: dict) -> int:
    """Append one verification record to a campaign; returns how many the campaign now holds.

    Parameters
    ----------
    path : path of the campaign file (``.h5``)
    record : dict
        What ``bendlab verify --json`` prints (``max_deviation_pct``, ``rms_deviation_pct``, ``pass``, ...),
        plus anything JSON-able (the measurement, the design's path).
    """
    rec = json_safe(record) | {"stored_at": utc_now()}
    json.dumps(rec)  # refuse a record that cannot be stored before touching the campaign
    with CampaignWriter.open(path) as writer:
        items = list(writer.meta.get("verifications", []))
        items.append(rec)
        writer.update_meta(verifications=items)
    return len(items)


def load_verifications(path: str | Path) -> list[dict]:
    """The verification records stored with a campaign, oldest first."""
    return list(load_metadata(path).get("verifications", []))
