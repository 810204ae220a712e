"""Pydantic response models of the data service (they make its OpenAPI schema)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class _Out(BaseModel):
    model_config = ConfigDict(frozen=True)


class Error(_Out):
    """Every refusal: 400 bad name, 401 token, 403 a link out of the data folder, 404 unknown, 409 damaged."""

    detail: str


class DamagedFile(_Out):
    """A test file the service cannot serve: damaged (truncated, unreadable) or linking out of the folder."""

    file: str
    reason: str


class CampaignSummary(_Out):
    """One campaign of ``GET /campaigns``.  A campaign whose metadata cannot be read is still listed, with
    ``error`` saying why and the figures null, so one damaged campaign never hides the others."""

    name: str
    material: str | None
    simulated: bool | None
    n_samples: int | None
    n_ok: int | None
    updated_at: str | None
    damaged: list[DamagedFile] = []
    error: str | None = None


class CampaignMetadata(_Out):
    name: str
    material: str
    printer: str
    operator: str
    schema_version: str
    software_version: str
    created_at: str
    updated_at: str
    force_target_n: float | None
    free_length_mm: float | None
    simulated: bool
    plan: list[str]
    damaged: list[DamagedFile] = []


class Column(_Out):
    name: str
    unit: str


class SampleRow(_Out):
    """One row of the samples table (docs/interfaces.md, section dataset); NaN is sent as null."""

    sample_id: str
    diameter_mm: float | None
    thickness_mm: float | None
    length_mm: float | None
    free_length_mm: float | None
    status: str
    reason: str
    force_n: float | None
    hold_max_error_n: float | None
    deflection_mm: float | None
    phi_rad: float | None
    arc_length_mm: float | None
    metric_per_mm: float | None
    photo_ref: str
    started_at: str
    finished_at: str
    sim_modulus_mpa: float | None = None
    sim_relaxed_modulus_mpa: float | None = None
    sim_tau_s: float | None = None


class SamplesTable(_Out):
    campaign: str
    columns: list[Column]
    rows: list[SampleRow]


class TestSummary(_Out):
    test_id: str
    sample_id: str
    attempt: int
    status: str
    reason: str
    interrupted: bool
    started_at: str
    finished_at: str


class TestRecord(_Out):
    """One stored test: everything but the bulk arrays (those have their own endpoints)."""

    campaign: str
    test_id: str
    sample_id: str
    attempt: int
    status: str
    reason: str
    interrupted: bool
    specimen: dict[str, float]
    results: dict[str, float | None]
    started_at: str
    finished_at: str
    retries: int
    trace_length: int
    photo: dict | None
    vision: dict | None
    config: dict | None
    config_hash: str
    sim: dict | None
    notes: dict
    links: dict[str, str]


class Trace(_Out):
    test_id: str
    units: dict[str, str]
    phase_names: list[str]
    time_s: list[float]
    force_n: list[float]
    position_mm: list[float]
    phase: list[int]


class ModelInfo(_Out):
    name: str
    size_bytes: int
    modified_at: str
