"""The campaign file's schema: column names and units, statuses, versions.

One place names every column of the samples table and its unit, so the writer, the reader, ``check``,
import/export and the data service cannot disagree.  Units are stored on every HDF5 dataset as a
``units`` attribute (NeXus convention); a column whose unit is ``""`` is a label, not a quantity.
"""

from __future__ import annotations

#: Version of the on-disk layout.  Bump on any change a reader must know about.
SCHEMA_VERSION = "1.0"

#: HDF5 file-format bounds of every file we write (``h5py.File(..., libver=HDF5_LIBVER)``).  Not
#: "latest": files in the HDF5 2.0 format (what recent h5py bundles) do not open in the HDF5 1.10-1.14
#: tools labs have (Debian's h5dump 1.10).  v110 is the lowest upper bound that has SWMR, should we need it.
HDF5_LIBVER = ("earliest", "v110")

#: Attribute prefix for our own (non-NeXus) attributes.
PREFIX = "bendlab_"

#: Test statuses.  ``ok``: measured; ``aborted``: the rig stopped the test (limit, operator stop);
#: ``failed``: the test could not be completed or measured (device error, vision error).
STATUSES = ("ok", "aborted", "failed")

#: The samples table as :func:`dataset.load` returns it: (column, unit, kind), in order.
#: kind is "str" or "float".  Units follow the column names (docs/interfaces.md, section dataset).
SAMPLE_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("sample_id", "", "str"),
    ("diameter_mm", "mm", "float"),
    ("thickness_mm", "mm", "float"),
    ("length_mm", "mm", "float"),
    ("free_length_mm", "mm", "float"),
    ("status", "", "str"),
    ("reason", "", "str"),
    ("force_n", "N", "float"),
    ("hold_max_error_n", "N", "float"),
    ("deflection_mm", "mm", "float"),
    ("phi_rad", "rad", "float"),
    ("arc_length_mm", "mm", "float"),
    ("metric_per_mm", "1/mm", "float"),
    ("photo_ref", "", "str"),
    ("started_at", "", "str"),
    ("finished_at", "", "str"),
)

#: Extra columns of simulated campaigns: the simulator's true material.
SIM_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("sim_modulus_mpa", "MPa", "float"),
    ("sim_relaxed_modulus_mpa", "MPa", "float"),
    ("sim_tau_s", "s", "float"),
    ("sim_effective_modulus_mpa", "MPa", "float"),
)

#: Map from ``sim_*`` column to the key of the simulator's truth dict.
SIM_TRUTH_KEYS = {"sim_modulus_mpa": "modulus_mpa", "sim_relaxed_modulus_mpa": "relaxed_modulus_mpa",
                  "sim_tau_s": "tau_s", "sim_effective_modulus_mpa": "effective_modulus_mpa"}

#: Campaign metadata keys (``dataset.load_metadata``).
METADATA_KEYS = ("material", "printer", "operator", "schema_version", "software_version", "created_at",
                 "updated_at", "force_target_n", "free_length_mm", "simulated")

#: Trace columns and their units.
TRACE_UNITS = {"time_s": "s", "force_n": "N", "position_mm": "mm", "phase": ""}


def unit_of(column: str) -> str:
    """The unit of a samples-table column (``KeyError`` for an unknown column).

    >>> unit_of("metric_per_mm")
    '1/mm'
    """
    for name, unit, _ in SAMPLE_COLUMNS + SIM_COLUMNS:
        if name == column:
            return unit
    raise KeyError(f"unknown samples column {column!r}")
