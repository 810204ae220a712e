"""The read-only data service over a folder of campaign files: an app factory, tested in-process.

URLs speak of campaigns (the stem of ``<data>/<name>.h5``) and tests (``S07.1``, or a sample id for the
test that represents the sample), never of file paths.  Names are checked against a strict pattern and
the resolved path must stay inside the data folder, so ``..`` or an encoded ``/`` is refused (400).
A configured token is required on every request (``Authorization: Bearer <token>``); binding to anything
but loopback without a token is refused at build time.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import math
import re
import secrets
from pathlib import Path

import numpy as np
from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import JSONResponse, Response

from confkit import Strict
from bendlab.service.models import (CampaignMetadata, CampaignSummary, Column, ModelInfo, SampleRow,
                                    SamplesTable, TestRecord, TestSummary, Trace)

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,99}$")
TEST_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}(\.[0-9]{1,4})?$")
TOKEN_ENV = "BENDLAB_TOKEN"


class ServiceSettings(Strict):
    """Settings of the data service.  ``data_dir``: folder of campaign files; ``token``: required on every
    request when set, and required to be set when ``host`` is not a loopback address."""

    data_dir: str
    host: str = "127.0.0.1"
    port: int = 8000
    token: str | None = None


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _finite(x):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


def _jsonable(obj):
    """Arrays to lists, NaN to None, numpy scalars to Python."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float):
        return _finite(obj)
    return obj


def build_app(settings: ServiceSettings) -> FastAPI:
    """The FastAPI app serving ``settings.data_dir`` read-only."""
    import dataset
    from dataset.schema import SAMPLE_COLUMNS, SIM_COLUMNS

    if not is_loopback(settings.host) and not settings.token:
        raise ValueError(f"refusing to serve on {settings.host} without a token: pass --token or set "
                         f"{TOKEN_ENV}, or bind to 127.0.0.1")
    root = Path(settings.data_dir).resolve()
    if not root.is_dir():
        raise ValueError(f"data folder {settings.data_dir} does not exist")

    app = FastAPI(title="bendlab data service", version=_version(),
                  description="Read-only access to bend-test campaigns: metadata, samples, traces, photos.")

    if settings.token:
        expected = settings.token.encode()

        @app.middleware("http")
        async def _check_token(request: Request, call_next):
            auth = request.headers.get("authorization", "")
            given = auth[7:].encode() if auth.lower().startswith("bearer ") else b""
            if not secrets.compare_digest(given, expected):
                return JSONResponse({"detail": "missing or wrong token: send 'Authorization: Bearer <token>'"},
                                    status_code=401, headers={"WWW-Authenticate": "Bearer"})
            return await call_next(request)

    def campaign_path(name: str) -> Path:
        if not NAME_RE.match(name):
            raise HTTPException(400, f"campaign name {name!r} refused: use letters, digits, '_' and '-'")
        path = (root / f"{name}.h5").resolve()
        if path.parent != root:
            raise HTTPException(400, f"campaign name {name!r} refused: it leaves the data folder")
        if not (dataset.tests_dir(path) / "campaign.json").is_file():
            raise HTTPException(404, f"no campaign {name!r}; GET /campaigns lists them")
        return path

    def test_entry(name: str, test_id: str, *, arrays: bool):
        path = campaign_path(name)
        if not TEST_RE.match(test_id):
            raise HTTPException(400, f"test id {test_id!r} refused: use a sample id (S07) or a test id (S07.1)")
        try:
            return dataset.load_test(path, test_id, arrays=arrays)
        except KeyError:
            raise HTTPException(404, f"no test {test_id!r} in campaign {name!r}; "
                                     f"GET /campaigns/{name}/tests lists them") from None

    @app.get("/campaigns", response_model=list[CampaignSummary], summary="List the campaigns")
    def list_campaigns():
        out = []
        for p in sorted(root.glob("*.h5")):
            if not NAME_RE.match(p.stem) or not (dataset.tests_dir(p) / "campaign.json").is_file():
                continue
            meta = dataset.load_metadata(p)
            table = dataset.load(p)
            out.append(CampaignSummary(name=p.stem, material=meta["material"], simulated=bool(meta["simulated"]),
                                       n_samples=len(table), n_ok=int((table["status"] == "ok").sum()),
                                       updated_at=meta["updated_at"]))
        return out

    @app.get("/campaigns/{name}", response_model=CampaignMetadata, summary="A campaign's metadata")
    def campaign_metadata(name: str):
        meta = dataset.load_metadata(campaign_path(name))
        return CampaignMetadata(name=name, plan=list(meta.get("plan", [])),
                                **{k: _finite(meta.get(k)) for k in CampaignMetadata.model_fields
                                   if k not in ("name", "plan")})

    @app.get("/campaigns/{name}/samples", response_model=SamplesTable, summary="The samples table (JSON)")
    def samples(name: str):
        path = campaign_path(name)
        table = dataset.load(path)
        units = {c: u for c, u, _ in SAMPLE_COLUMNS + SIM_COLUMNS}
        rows = [SampleRow(**_jsonable(r)) for r in table.to_dict(orient="records")]
        return SamplesTable(campaign=name, columns=[Column(name=c, unit=units[c]) for c in table.columns], rows=rows)

    @app.get("/campaigns/{name}/samples.csv", summary="The samples table (CSV)",
             response_class=Response, responses={200: {"content": {"text/csv": {}}}})
    def samples_csv(name: str):
        table = dataset.load(campaign_path(name))
        return Response(table.to_csv(index=False), media_type="text/csv",
                        headers={"Content-Disposition": f'attachment; filename="{name}-samples.csv"'})

    @app.get("/campaigns/{name}/tests", response_model=list[TestSummary], summary="Every stored test (attempt)")
    def tests(name: str):
        return [TestSummary(**_jsonable(r)) for r in dataset.list_tests(campaign_path(name)).to_dict(orient="records")]

    @app.get("/campaigns/{name}/tests/{test_id}", response_model=TestRecord, summary="One test's record")
    def test_record(name: str, test_id: str):
        e = test_entry(name, test_id, arrays=True)
        base = f"/campaigns/{name}/tests/{e.test_id}"
        links = {"trace": f"{base}/trace"}
        if e.photo is not None:
            links |= {"photo": f"{base}/photo.png", "overlay": f"{base}/overlay.png"}
        photo = None if e.photo is None else {**_jsonable(e.photo_info), "shape": list(e.photo.shape),
                                             "dtype": str(e.photo.dtype)}
        return TestRecord(
            campaign=name, test_id=e.test_id, sample_id=e.sample_id, attempt=e.attempt, status=e.status,
            reason=e.reason, interrupted=e.interrupted,
            specimen={k: getattr(e, k) for k in ("diameter_mm", "thickness_mm", "length_mm", "free_length_mm")},
            results={k: _finite(getattr(e, k)) for k in ("force_target_n", "force_n", "hold_max_error_n",
                                                         "hold_duration_s", "deflection_mm", "phi_rad",
                                                         "arc_length_mm", "metric_per_mm")},
            started_at=e.started_at, finished_at=e.finished_at, retries=e.retries,
            trace_length=len(e.traces.get("time_s", ())), photo=photo, vision=_jsonable(e.vision),
            config=e.config, config_hash=e.config_hash, sim=_jsonable(e.sim), notes=e.notes, links=links)

    @app.get("/campaigns/{name}/tests/{test_id}/trace", response_model=Trace,
             summary="Force and position against time (JSON; ?format=csv for CSV)",
             responses={200: {"content": {"text/csv": {}}}})
    def trace(name: str, test_id: str, format: str = "json"):
        e = test_entry(name, test_id, arrays=True)
        if not e.traces:
            raise HTTPException(404, f"test {e.test_id} has no traces (imported bench data)")
        tr = {k: np.asarray(e.traces[k]) for k in ("time_s", "force_n", "position_mm")}
        phase = np.asarray(e.traces.get("phase", np.zeros(len(tr["time_s"]), dtype=int)), dtype=int)
        if format == "csv":
            lines = ["time_s,force_n,position_mm,phase"]
            lines += [f"{t!r},{f!r},{x!r},{e.phase_names[p] if p < len(e.phase_names) else p}"
                      for t, f, x, p in zip(tr["time_s"].tolist(), tr["force_n"].tolist(),
                                            tr["position_mm"].tolist(), phase.tolist())]
            return Response("\n".join(lines) + "\n", media_type="text/csv")
        if format != "json":
            raise HTTPException(400, f"format {format!r}: use json or csv")
        return Trace(test_id=e.test_id, units={"time_s": "s", "force_n": "N", "position_mm": "mm", "phase": ""},
                     phase_names=list(e.phase_names), phase=phase.tolist(),
                     **{k: v.astype(float).tolist() for k, v in tr.items()})

    @app.get("/campaigns/{name}/tests/{test_id}/photo.png", summary="The raw photo (PNG, 8 or 16 bit)",
             response_class=Response, responses={200: {"content": {"image/png": {}}}})
    def photo(name: str, test_id: str):
        from bendlab.service.images import png_bytes

        e = test_entry(name, test_id, arrays=True)
        if e.photo is None:
            raise HTTPException(404, f"test {e.test_id} has no photo")
        return Response(png_bytes(e.photo), media_type="image/png")

    @app.get("/campaigns/{name}/tests/{test_id}/overlay.png",
             summary="The photo with the measured centerline drawn on it (PNG, 8 bit)",
             response_class=Response, responses={200: {"content": {"image/png": {}}}})
    def overlay(name: str, test_id: str):
        from bendlab.service.images import overlay_png

        e = test_entry(name, test_id, arrays=True)
        if e.photo is None:
            raise HTTPException(404, f"test {e.test_id} has no photo")
        return Response(overlay_png(e.photo, e.vision), media_type="image/png")

    @app.get("/models", response_model=list[ModelInfo], summary="Trained model files in <data>/models")
    def models():
        folder = root / "models"
        if not folder.is_dir():
            return []
        return [ModelInfo(name=p.name, size_bytes=p.stat().st_size,
                          modified_at=_dt.datetime.fromtimestamp(p.stat().st_mtime, _dt.timezone.utc)
                          .isoformat(timespec="seconds"))
                for p in sorted(folder.iterdir()) if p.is_file() and not p.name.startswith(".")]

    return app


def _version() -> str:
    from bendlab import __version__

    return __version__
