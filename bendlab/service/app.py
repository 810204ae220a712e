"""The read-only data service over a folder of campaign files: an app factory, tested in-process.

URLs speak of campaigns (the stem of ``<data>/<name>.h5``) and tests (``S07.1``, or a sample id for the
test that represents the sample), never of file paths.  Names are checked against a strict pattern (declared
in the OpenAPI schema), so ``..`` or an encoded ``/`` is refused (400).  Every path the service opens is
resolved first and must stay inside the data folder: a campaign file, ``NAME.tests`` folder, test file or
models folder that is a link to somewhere else is refused (403) and left out of listings, with a warning
in the log.  A configured token is required on every request (``Authorization: Bearer <token>``); binding
to anything but loopback without a token of at least :data:`MIN_PUBLIC_TOKEN_CHARS` characters is refused
at build time.

Damaged data never takes the service down: a test file that cannot be read is answered 409 (naming the
file), left out of ``/tests`` and reported in its campaign's ``damaged`` list, and the other tests are served;
a campaign whose metadata cannot be read is listed by ``GET /campaigns`` with an ``error`` instead.
409 Conflict, not 5xx: the request is sound and names something that exists, but the stored state conflicts
with answering it until the file is repaired (``bendlab dataset check --repair``); a 5xx would say the
service is broken and invite retries that cannot help, and a 404 would say the test does not exist.

The live bench page (``/bench``, :mod:`bendlab.service.bench`) is the one part that writes into the data
folder: a control request (pause, resume, abort) for a running campaign's runner, and its line in the
campaign's log.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import logging
import math
import re
import secrets
from pathlib import Path
from typing import Literal

import numpy as np
from fastapi import FastAPI, HTTPException, Path as PathParam, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response

from confkit import Strict
from recordkit import json_safe
from bendlab.service.models import (CampaignMetadata, CampaignSummary, Column, DamagedFile, Error, ModelInfo,
                                    SampleRow, SamplesTable, TestRecord, TestSummary, Trace)

log = logging.getLogger(__name__)

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,99}$")
TEST_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}(\.[0-9]{1,4})?$")
TOKEN_ENV = "BENDLAB_TOKEN"
#: A token guarding a public bind is the only thing between the network and the data; 16 characters of
#: ``secrets.token_urlsafe`` are 96 bits, beyond online guessing, while a short word is not.
MIN_PUBLIC_TOKEN_CHARS = 16
#: What reading a damaged file raises: h5py's OSError for a truncated or garbled HDF5 file, ValueError
#: (dataset.CampaignError and its DamagedFileError, JSONDecodeError) for bad content, KeyError and TypeError
#: for a file missing a dataset or holding an attribute of the wrong type.
_DAMAGE = (OSError, ValueError, KeyError, TypeError)
_LINK_OUT = "links outside the data folder"
_NAME_HELP = "use letters, digits, '_' and '-'"
_TEST_HELP = "use a sample id (S07) or a test id (S07.1)"


class ServiceSettings(Strict):
    """Settings of the service.  ``data_dir``: folder of campaign files (the data API); ``workspace_dir``:
    the design studio's folder (its pages and API, docs/studio.md), with ``models_dir`` the thickness models
    it offers; at least one of the two folders.  ``token``: required on every request and socket when set,
    and required to be set when ``host`` is not a loopback address."""

    data_dir: str | None = None
    workspace_dir: str | None = None
    models_dir: str | None = None
    host: str = "127.0.0.1"
    port: int = 8000
    token: str | None = None
    max_upload_bytes: int | None = None
    max_triangles: int | None = None
    #: where the studio's hollowing runs (bendlab.executors): "local" (in the job's own process) or a cluster
    executor: str = "local"


def _checked_token(settings: ServiceSettings) -> str | None:
    """The token to require (surrounding whitespace removed), or None; refuses what cannot guard a bind."""
    token = settings.token
    if token is not None:
        # HTTP strips whitespace around header values, so a token with a space at either end could never match
        token = token.strip()
        if not token:
            raise ValueError("the token is empty or only whitespace: pass a real one (for example "
                             "`python -c 'import secrets; print(secrets.token_urlsafe(16))'`)")
        if any(not c.isprintable() or c.isspace() for c in token) or not token.isascii():
            raise ValueError("the token holds whitespace, control or non-ASCII characters, which an "
                             "Authorization header cannot carry: use letters, digits and punctuation")
    if is_loopback(settings.host):
        return token
    if token is None:
        raise ValueError(f"refusing to serve on {settings.host} without a token: pass --token or set "
                         f"{TOKEN_ENV}, or bind to 127.0.0.1")
    if len(token) < MIN_PUBLIC_TOKEN_CHARS:
        raise ValueError(f"refusing to serve on {settings.host} with a {len(token)}-character token: a public bind "
                         f"needs at least {MIN_PUBLIC_TOKEN_CHARS} characters so it cannot be guessed "
                         "(`python -c 'import secrets; print(secrets.token_urlsafe(16))'` makes one)")
    return token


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


#: What each error status means, in the OpenAPI schema of every route that can answer it.
_WHY = {400: "A name or option refused (the detail says which and why)",
        401: "Missing or wrong token",
        403: "A file or folder that links outside the data folder: never served",
        404: "No such campaign, test, trace or photo",
        409: "The stored file is damaged (the detail names it): run `bendlab dataset check --repair`"}
_NAME_PARAM = PathParam(pattern=NAME_RE.pattern, max_length=100,
                        description="Campaign name: the stem of <data>/<name>.h5")
_TEST_PARAM = PathParam(pattern=TEST_RE.pattern, max_length=69,
                        description="Test id (S07.1) or a sample id (S07) for the test that represents it")
_PNG = {200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}}, "description": "PNG"}}
_CSV = {"content": {"text/csv": {"schema": {"type": "string"}}}}


def build_app(settings: ServiceSettings) -> FastAPI:
    """The FastAPI app serving ``settings.data_dir`` read-only and/or the studio of ``workspace_dir``.

    Raises
    ------
    ValueError
        No folder given, a folder does not exist, or the token is missing, blank or too short for a public
        bind.
    """
    token = _checked_token(settings)
    if settings.data_dir is None and settings.workspace_dir is None:
        raise ValueError("nothing to serve: give --data (a folder of campaign files) and/or --workspace "
                         "(the design studio's folder)")
    root = None if settings.data_dir is None else Path(settings.data_dir).resolve()
    if root is not None and not root.is_dir():
        raise ValueError(f"data folder {settings.data_dir} does not exist")
    studio = _studio(settings) if settings.workspace_dir is not None else None
    app = FastAPI(title="bendlab service", version=_version(),
                  description="Read-only access to bend-test campaigns (metadata, samples, traces, photos) "
                              "and the design studio (/studio).")
    _same_origin_writes(app)
    if token:
        _require_token(app, token)
    app.state.socket_gate = _socket_gate(token)
    app.add_exception_handler(RequestValidationError, _refused)
    if studio is not None:
        from bendlab.service.studio.routes import register_studio

        register_studio(app, studio)
    if root is None:
        _answer_400_in_schema(app, token=bool(token))
        return app
    store = _Campaigns(root)

    def errors(*codes: int) -> dict:
        """The error responses of a route answering ``codes`` (and 401 when a token is required)."""
        codes = codes + ((401,) if token else ())
        return {c: {"model": Error, "description": _WHY[c]} for c in sorted(codes)}

    _campaign_routes(app, store, errors)
    _test_routes(app, store, errors)
    _model_routes(app, store, errors)
    from bendlab.service.bench import register_bench

    register_bench(app, store, token=token)  # the live bench page, /bench
    _answer_400_in_schema(app, token=bool(token))
    return app


def _studio(settings: ServiceSettings):
    from bendlab.service.studio.routes import Studio
    from bendlab.service.studio.workspace import ModelShelf, Workspace

    limits = {k: v for k, v in (("max_upload_bytes", settings.max_upload_bytes),
                                ("max_triangles", settings.max_triangles)) if v is not None}
    from bendlab.executors import parse_address

    parse_address(settings.executor)  # ConfigError (a ValueError) names a bad address before serving
    return Studio(Workspace(settings.workspace_dir, **limits), ModelShelf(settings.models_dir),
                  executor=settings.executor)


#: The cookie a page gets from ``?token=``: HttpOnly (scripts cannot read it), SameSite=Strict (other sites'
#: pages cannot make the browser send it), so a browser can open the studio's pages, modules and socket,
#: which cannot carry an Authorization header.
TOKEN_COOKIE = "bendlab_token"


def _given_token(headers, cookies, query) -> bytes:
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip().encode()
    return (cookies.get(TOKEN_COOKIE) or query.get("token") or "").strip().encode()


def _require_token(app: FastAPI, token: str) -> None:
    """Every request must carry the token (compared in constant time), else 401: ``Authorization: Bearer
    <token>``, or the cookie a ``GET ...?token=<token>`` sets before redirecting to the URL without it."""
    expected = token.encode()

    @app.middleware("http")
    async def _check_token(request: Request, call_next):
        if not secrets.compare_digest(_given_token(request.headers, request.cookies, request.query_params), expected):
            return JSONResponse({"detail": "missing or wrong token: send 'Authorization: Bearer <token>', or "
                                           "open the page as /studio?token=<token>"},
                                status_code=401, headers={"WWW-Authenticate": "Bearer"})
        if "token" in request.query_params and request.method == "GET":
            from fastapi.responses import RedirectResponse

            url = request.url.remove_query_params("token")
            resp = RedirectResponse(str(url.path) + (f"?{url.query}" if url.query else ""), status_code=303)
            resp.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="strict", path="/")
            return resp
        return await call_next(request)


def _origin_ok(headers) -> bool:
    """No ``Origin`` (not a browser page), or the page's origin is this server's own host."""
    origin = headers.get("origin")
    if origin is None:
        return True
    from urllib.parse import urlsplit

    return urlsplit(origin).netloc == headers.get("host", "")


def _same_origin_writes(app: FastAPI) -> None:
    """Refuse (403) a write that a page of another site makes the browser send: without a token on
    loopback, any site the designer visits could otherwise upload to the workspace or start jobs."""

    @app.middleware("http")
    async def _check_origin(request: Request, call_next):
        if request.method not in ("GET", "HEAD", "OPTIONS") and not _origin_ok(request.headers):
            return JSONResponse({"detail": f"refused a {request.method} from a page of another site "
                                           f"({request.headers.get('origin')})"}, status_code=403)
        return await call_next(request)


def _socket_gate(token: str | None):
    """The check a WebSocket handshake passes before it is accepted: same origin, and the token (cookie,
    ``?token=`` or bearer header) when one is required.  HTTP middleware does not see sockets."""
    expected = None if token is None else token.encode()

    def gate(socket) -> bool:
        if not _origin_ok(socket.headers):
            return False
        if expected is None:
            return True
        return secrets.compare_digest(_given_token(socket.headers, socket.cookies, socket.query_params), expected)

    return gate


async def _refused(request: Request, exc: RequestValidationError):
    # names are refused with 400 and one readable sentence (the schema's `pattern` says the same), not
    # FastAPI's 422 list: a bad name is a bad request, and clients read `detail` as text everywhere
    return JSONResponse({"detail": "; ".join(_refusal(e) for e in exc.errors())}, status_code=400)


class _Campaigns:
    """The data folder as the routes read it: campaign and test names to files that stay inside it, and the
    readers that serve what can be read of a damaged campaign (raising HTTPException with the status)."""

    def __init__(self, root: Path):
        self.root = root

    def inside(self, p: Path) -> bool:
        return p.resolve().is_relative_to(self.root)

    def shown(self, p: Path) -> str:
        return p.relative_to(self.root).as_posix()

    def clean(self, exc: Exception) -> str:
        # a reason goes to clients: say what failed, but never where the data folder lies on the server.
        # dataset.DamagedFileError carries its own reason (its message starts with the file, named anyway)
        reason = getattr(exc, "reason", None) if getattr(exc, "file", None) else None
        return (str(reason) if reason else f"{type(exc).__name__}: {exc}").replace(str(self.root), "<data>")

    def campaign_path(self, name: str) -> Path:
        import dataset

        if not NAME_RE.fullmatch(name):
            raise HTTPException(400, f"campaign name {name!r} refused: {_NAME_HELP}")
        path = self.root / f"{name}.h5"
        folder = dataset.tests_dir(path)
        for p in (path, folder, folder / "campaign.json"):
            if (p.exists() or p.is_symlink()) and not self.inside(p):
                log.warning("refused campaign %r: %s %s", name, p, _LINK_OUT)
                raise HTTPException(403, f"campaign {name!r} refused: {self.shown(p)} {_LINK_OUT}")
        if not (folder / "campaign.json").is_file():
            raise HTTPException(404, f"no campaign {name!r}; GET /campaigns lists them")
        return path

    def links_out(self, path: Path) -> list[DamagedFile]:
        import dataset
        from dataset.store import test_files

        out = []
        for p in test_files(dataset.tests_dir(path)):
            if not self.inside(p):
                log.warning("not serving %s: it %s", p, _LINK_OUT)
                out.append(DamagedFile(file=p.name, reason=_LINK_OUT))
        return out

    def scan(self, path: Path) -> tuple[list, list[DamagedFile]]:
        """The campaign's readable test entries (scalars) and the files left out, with why."""
        import dataset
        from dataset.store import test_files

        entries, problems = [], []
        for p in test_files(dataset.tests_dir(path)):
            if not self.inside(p):
                problems.append(DamagedFile(file=p.name, reason=_LINK_OUT))
                continue
            try:
                entries.append(dataset.read_test(p, arrays=False))
            except _DAMAGE as exc:
                log.warning("not serving damaged test file %s: %s", p, exc)
                problems.append(DamagedFile(file=p.name, reason=self.clean(exc)))
        return entries, problems

    def damage(self, path: Path, links: list[DamagedFile]) -> list[DamagedFile]:
        """Damaged test files, and campaign.json when it is served from the index's copy."""
        import dataset
        from dataset.store import read_meta_report

        root = self.root
        out = []
        try:
            why = read_meta_report(path)[1]
            if why:
                out.append(DamagedFile(file=dataset.store.META_NAME, reason=why.replace(str(root), "<data>")))
        except _DAMAGE:
            pass  # no metadata at all: the campaign is listed with its error instead
        # the dataset layer's report opens every test file, links out of the folder too: only without them
        if not links:
            try:
                return out + [DamagedFile(file=str(f), reason=str(r).replace(str(root), "<data>"))
                              for f, r in dataset.damaged_files(path)]
            except _DAMAGE as exc:
                log.warning("%s: cannot list its damaged files: %s", path, exc)
        return out + self.scan(path)[1]

    def stored_meta(self, path: Path, name: str) -> dict:
        from dataset.store import read_meta

        try:
            return read_meta(path)
        except _DAMAGE as exc:
            log.warning("%s: campaign metadata unreadable: %s", path, exc)
            raise HTTPException(409, f"campaign {name!r}: its campaign.json cannot be read ({self.clean(exc)}); "
                                     "run `bendlab dataset check --repair`") from None

    def metadata_of(self, path: Path, name: str, links: list[DamagedFile]) -> dict:
        import dataset

        if not links:
            try:
                return dataset.load_metadata(path)
            except _DAMAGE as exc:  # a damaged test file or campaign.json: build it from what can be read
                log.warning("%s: reading its test files one by one: %s", path, exc)
        meta = dict(self.stored_meta(path, name))
        entries, _ = self.scan(path)
        # as dataset.load_metadata derives them when the index lags: from the tests, ok ones first
        ok = [e for e in entries if e.status == "ok"] or entries
        if meta.get("force_target_n") is None and ok:
            meta["force_target_n"] = ok[0].force_target_n
        if meta.get("free_length_mm") is None and ok:
            meta["free_length_mm"] = ok[0].free_length_mm
        meta["updated_at"] = max([meta.get("created_at", "")] + [e.finished_at for e in entries if e.finished_at])
        return meta

    def table_of(self, path: Path, name: str, links: list[DamagedFile]):
        import dataset
        from dataset.store import samples_frame

        if not links:
            try:
                return dataset.load(path)
            except _DAMAGE as exc:
                log.warning("%s: reading its test files one by one: %s", path, exc)
        meta = self.stored_meta(path, name)
        entries, _ = self.scan(path)
        return samples_frame(entries, simulated=bool(meta.get("simulated")), order=meta.get("plan", ()))

    def test_entry(self, name: str, test_id: str, *, arrays: bool):
        import dataset

        path = self.campaign_path(name)
        if not TEST_RE.fullmatch(test_id):
            raise HTTPException(400, f"test id {test_id!r} refused: {_TEST_HELP}")
        target = self._test_file(path, name, test_id)
        if not (target.is_file() or target.is_symlink()):
            raise HTTPException(404, f"no test {test_id!r} in campaign {name!r}; "
                                     f"GET /campaigns/{name}/tests lists them")
        if not self.inside(target):
            log.warning("refused test %s of campaign %r: %s %s", test_id, name, target, _LINK_OUT)
            raise HTTPException(403, f"test {test_id!r} of campaign {name!r} refused: its file "
                                     f"{self.shown(target)} {_LINK_OUT}")
        try:
            return dataset.read_test(target, arrays=arrays)
        except _DAMAGE as exc:
            log.warning("refused damaged test file %s: %s", target, exc)
            raise HTTPException(409, f"test {test_id!r} of campaign {name!r}: its file {self.shown(target)} is "
                                     f"damaged ({self.clean(exc)}); run `bendlab dataset check --repair`") from None

    def _test_file(self, path: Path, name: str, test_id: str) -> Path:
        """The file of a test id, or of the test that represents a sample id (403 / 409 / 404 without one)."""
        import dataset
        from dataset.store import choose_sample_entries

        folder = dataset.tests_dir(path)
        if "." in test_id:
            return folder / f"{test_id}.h5"
        entries, problems = self.scan(path)
        chosen = choose_sample_entries(entries).get(test_id)
        if chosen is None:
            mine = [d for d in problems if d.file.startswith(f"{test_id}.")]
            if mine:
                raise HTTPException(403 if all(d.reason == _LINK_OUT for d in mine) else 409,
                                    f"sample {test_id!r} of campaign {name!r}: no test file can be served: "
                                    + "; ".join(f"{d.file} {d.reason}" if d.reason == _LINK_OUT
                                                else f"{d.file} is damaged ({d.reason})" for d in mine))
            raise HTTPException(404, f"no test of sample {test_id!r} in campaign {name!r}; "
                                     f"GET /campaigns/{name}/tests lists them")
        return folder / chosen.file_name


def _campaign_routes(app: FastAPI, store: _Campaigns, errors) -> None:
    """``/campaigns``, ``/campaigns/{name}`` and its samples table (JSON and CSV)."""
    from dataset.schema import SAMPLE_COLUMNS, SIM_COLUMNS

    @app.get("/campaigns", response_model=list[CampaignSummary], summary="List the campaigns",
             responses=errors())
    def list_campaigns():
        listed = ((p.stem, _listed_path(store, p)) for p in sorted(store.root.glob("*.h5")))
        return [_summary(store, path, name) for name, path in listed if path is not None]

    @app.get("/campaigns/{name}", response_model=CampaignMetadata, summary="A campaign's metadata",
             responses=errors(400, 403, 404, 409))
    def campaign_metadata(name: str = _NAME_PARAM):
        path = store.campaign_path(name)
        links = store.links_out(path)
        meta = store.metadata_of(path, name, links)
        return CampaignMetadata(name=name, plan=list(meta.get("plan", [])), damaged=store.damage(path, links),
                                **{k: _finite(meta.get(k)) for k in CampaignMetadata.model_fields
                                   if k not in ("name", "plan", "damaged")})

    @app.get("/campaigns/{name}/samples", response_model=SamplesTable, summary="The samples table (JSON)",
             responses=errors(400, 403, 404, 409))
    def samples(name: str = _NAME_PARAM):
        path = store.campaign_path(name)
        table = store.table_of(path, name, store.links_out(path))
        units = {c: u for c, u, _ in SAMPLE_COLUMNS + SIM_COLUMNS}
        rows = [SampleRow(**json_safe(r)) for r in table.to_dict(orient="records")]
        return SamplesTable(campaign=name, columns=[Column(name=c, unit=units[c]) for c in table.columns], rows=rows)

    @app.get("/campaigns/{name}/samples.csv", summary="The samples table (CSV)", response_class=Response,
             responses={200: {**_CSV, "description": "CSV"}, **errors(400, 403, 404, 409)})
    def samples_csv(name: str = _NAME_PARAM):
        path = store.campaign_path(name)
        table = store.table_of(path, name, store.links_out(path))
        return Response(table.to_csv(index=False), media_type="text/csv",
                        headers={"Content-Disposition": f'attachment; filename="{name}-samples.csv"'})


def _listed_path(store: _Campaigns, p: Path) -> Path | None:
    """The campaign ``GET /campaigns`` lists for ``<data>/<p>``, or None: not a campaign's name, not a campaign,
    or one whose files link out of the folder."""
    if not NAME_RE.fullmatch(p.stem):
        return None
    try:
        return store.campaign_path(p.stem)
    except HTTPException:  # not a campaign (404), or one that links out (403, warned): not listed
        return None


def _summary(store: _Campaigns, path: Path, name: str) -> CampaignSummary:
    """One campaign's line in ``GET /campaigns``: its figures, or the error that keeps them from being read."""
    try:
        links = store.links_out(path)
        meta = store.metadata_of(path, name, links)
        table = store.table_of(path, name, links)
        return CampaignSummary(name=name, material=meta["material"], simulated=bool(meta["simulated"]),
                               n_samples=len(table), n_ok=int((table["status"] == "ok").sum()),
                               updated_at=meta["updated_at"], damaged=store.damage(path, links))
    except (HTTPException, *_DAMAGE) as exc:
        reason = exc.detail if isinstance(exc, HTTPException) else store.clean(exc)
        log.warning("campaign %s listed as damaged: %s", name, reason)
        return CampaignSummary(name=name, material=None, simulated=None, n_samples=None, n_ok=None,
                               updated_at=None, error=reason)


def _test_routes(app: FastAPI, store: _Campaigns, errors) -> None:
    """``/campaigns/{name}/tests``, one test's record, its trace, photo and overlay."""

    @app.get("/campaigns/{name}/tests", response_model=list[TestSummary],
             summary="Every stored test (attempt); damaged files are left out (the campaign's `damaged` names them)",
             responses=errors(400, 403, 404, 409))
    def tests(name: str = _NAME_PARAM):
        path = store.campaign_path(name)
        entries, _ = store.scan(path)
        return [TestSummary(test_id=e.test_id, sample_id=e.sample_id, attempt=e.attempt, status=e.status,
                            reason=e.reason, interrupted=e.interrupted, started_at=e.started_at,
                            finished_at=e.finished_at)
                for e in sorted(entries, key=lambda e: (e.sample_id, e.attempt))]

    @app.get("/campaigns/{name}/tests/{test_id}", response_model=TestRecord, summary="One test's record",
             responses=errors(400, 403, 404, 409))
    def test_record(name: str = _NAME_PARAM, test_id: str = _TEST_PARAM):
        return _record(name, store.test_entry(name, test_id, arrays=True))

    @app.get("/campaigns/{name}/tests/{test_id}/trace", response_model=Trace,
             summary="Force and position against time (JSON; ?format=csv for CSV)",
             responses={200: _CSV, **errors(400, 403, 404, 409)})
    def trace(name: str = _NAME_PARAM, test_id: str = _TEST_PARAM, format: Literal["json", "csv"] = "json"):
        return _trace(store.test_entry(name, test_id, arrays=True), format)

    @app.get("/campaigns/{name}/tests/{test_id}/photo.png", summary="The raw photo (PNG, 8 or 16 bit)",
             response_class=Response, responses={**_PNG, **errors(400, 403, 404, 409)})
    def photo(name: str = _NAME_PARAM, test_id: str = _TEST_PARAM):
        from bendlab.service.images import png_bytes

        e = store.test_entry(name, test_id, arrays=True)
        if e.photo is None:
            raise HTTPException(404, f"test {e.test_id} has no photo")
        return Response(png_bytes(e.photo), media_type="image/png")

    @app.get("/campaigns/{name}/tests/{test_id}/overlay.png",
             summary="The photo with the measured centerline drawn on it (PNG, 8 bit)",
             response_class=Response, responses={**_PNG, **errors(400, 403, 404, 409)})
    def overlay(name: str = _NAME_PARAM, test_id: str = _TEST_PARAM):
        from bendlab.service.images import overlay_png

        e = store.test_entry(name, test_id, arrays=True)
        if e.photo is None:
            raise HTTPException(404, f"test {e.test_id} has no photo")
        return Response(overlay_png(e.photo, e.vision), media_type="image/png")


def _record(name: str, e) -> TestRecord:
    """One test's record (a :class:`dataset.TestEntry` read with its arrays) with links to its trace and
    photos."""
    base = f"/campaigns/{name}/tests/{e.test_id}"
    links = {"trace": f"{base}/trace"}
    if e.photo is not None:
        links |= {"photo": f"{base}/photo.png", "overlay": f"{base}/overlay.png"}
    photo = None if e.photo is None else {**json_safe(e.photo_info), "shape": list(e.photo.shape),
                                         "dtype": str(e.photo.dtype)}
    return TestRecord(
        campaign=name, test_id=e.test_id, sample_id=e.sample_id, attempt=e.attempt, status=e.status,
        reason=e.reason, interrupted=e.interrupted,
        specimen={k: getattr(e, k) for k in ("diameter_mm", "thickness_mm", "length_mm", "free_length_mm")},
        results={k: _finite(getattr(e, k)) for k in ("force_target_n", "force_n", "hold_max_error_n",
                                                     "hold_duration_s", "deflection_mm", "phi_rad",
                                                     "arc_length_mm", "metric_per_mm")},
        started_at=e.started_at, finished_at=e.finished_at, retries=e.retries,
        trace_length=len(e.traces.get("time_s", ())), photo=photo, vision=json_safe(e.vision),
        config=e.config, config_hash=e.config_hash, sim=json_safe(e.sim), notes=e.notes, links=links)


def _trace(e, format: str):
    """A test's force and position against time (s, N, mm) with its phases: a Trace, or CSV text."""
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
    return Trace(test_id=e.test_id, units={"time_s": "s", "force_n": "N", "position_mm": "mm", "phase": ""},
                 phase_names=list(e.phase_names), phase=phase.tolist(),
                 **{k: v.astype(float).tolist() for k, v in tr.items()})


def _model_routes(app: FastAPI, store: _Campaigns, errors) -> None:
    """``/models``: the trained model files in ``<data>/models``."""

    @app.get("/models", response_model=list[ModelInfo], summary="Trained model files in <data>/models",
             responses=errors(403))
    def models():
        folder = store.root / "models"
        if folder.is_symlink() and not store.inside(folder):
            log.warning("refused the models folder %s: it %s", folder, _LINK_OUT)
            raise HTTPException(403, f"the models folder {_LINK_OUT}: it is not served")
        if not folder.is_dir():
            return []
        out = []
        for p in sorted(folder.iterdir()):
            if p.name.startswith(".") or not p.is_file():
                continue
            if not store.inside(p):
                log.warning("not listing model file %s: it %s", p, _LINK_OUT)
                continue
            st = p.stat()
            out.append(ModelInfo(name=p.name, size_bytes=st.st_size,
                                 modified_at=_dt.datetime.fromtimestamp(st.st_mtime, _dt.timezone.utc)
                                 .isoformat(timespec="seconds")))
        return out


def _answer_400_in_schema(app: FastAPI, *, token: bool) -> None:
    """The OpenAPI schema as the app answers: validation errors 400 (never 422), the bearer token when
    required."""
    schema_of = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = schema_of()
            # validation errors are answered 400 (see _refused), never 422: say so in the schema too
            for item in schema.get("paths", {}).values():
                for op in item.values():
                    op.get("responses", {}).pop("422", None)
            comps = schema.setdefault("components", {})
            for unused in ("HTTPValidationError", "ValidationError"):
                comps.get("schemas", {}).pop(unused, None)
            if token:
                comps["securitySchemes"] = {"bearer": {"type": "http", "scheme": "bearer"}}
                schema["security"] = [{"bearer": []}]
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi


def _refusal(error: dict) -> str:
    """One validation error as a sentence: the campaign and test names get their own advice."""
    where = error.get("loc", ())[-1] if error.get("loc") else "request"
    given = error.get("input")
    if where == "name":
        return f"campaign name {given!r} refused: {_NAME_HELP}"
    if where == "test_id":
        return f"test id {given!r} refused: {_TEST_HELP}"
    if where == "format":
        return f"format {given!r} refused: use json or csv"
    return f"{where} {given!r} refused: {error.get('msg', 'invalid')}"

def _version() -> str:
    from bendlab import __version__

    return __version__
