"""Schemathesis against the data service, in-process (ASGI): every route, generated names, all default checks.

The data folder holds the hostile cases too (a damaged test file, a test file linked outside the folder), and
the generated cases are followed by explicit ones naming real campaigns and tests, so the 200, 403 and 409
answers are checked against the schema, not only the 400 and 404 that random names get.  The example count
is bounded (``MAX_EXAMPLES`` per route) so the whole module stays well under a minute on two cores.
"""

import os
import warnings

import pytest

pytest.importorskip("schemathesis")  # in the `test` extra; skip rather than fail where it is not installed
import schemathesis  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from schemathesis import GenerationMode  # noqa: E402

import dataset  # noqa: E402
from bendlab.service import ServiceSettings, build_app  # noqa: E402
from tests.dataset.synth import make_entry  # noqa: E402

TOKEN = "integrity-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
MAX_EXAMPLES = 15


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    base = tmp_path_factory.mktemp("schemathesis")
    root, outside = base / "data", base / "outside"
    root.mkdir()
    outside.mkdir()
    with dataset.CampaignWriter.create(root / "tpu-a.h5", material="tpu-a", simulated=True,
                                       plan=["S01", "S02", "S03"]) as w:
        w.add_test(make_entry("S01", seed=1))
        w.add_test(make_entry("S02", 1, status="aborted", reason="force ceiling reached", seed=2))
        w.add_test(make_entry("S02", 2, thickness_mm=3.0, seed=3))
        w.add_test(make_entry("S03", seed=4))
    damaged = root / "tpu-a.tests" / "S03.1.h5"
    damaged.write_bytes(damaged.read_bytes()[:2000])
    with dataset.CampaignWriter.create(outside / "other.h5", material="secret", plan=["X01"]) as w:
        w.add_test(make_entry("X01", seed=5))
    os.symlink(outside / "other.tests" / "X01.1.h5", root / "tpu-a.tests" / "X01.1.h5")
    (root / "bench.csv").write_text("sample_id,diameter_mm,thickness_mm,length_mm,free_length_mm,force_n,"
                                    "deflection_mm,phi_deg\nB01,8,1.5,100,80,0.373,25,35\n")
    dataset.import_csv(root / "bench.csv", material="pla", out=root / "manual.h5")
    (root / "models").mkdir()
    (root / "models" / "tpu-a.json").write_text("{}")
    return root


@pytest.fixture(scope="module")
def api_schema(data_dir):
    app = build_app(ServiceSettings(data_dir=str(data_dir), host="0.0.0.0", token=TOKEN))
    with warnings.catch_warnings():
        # starlette's test client (which schemathesis drives ASGI apps with) announces a move to httpx2
        warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient` is deprecated")
        return schemathesis.openapi.from_asgi("/openapi.json", app, headers=AUTH)


PATHS = ["/campaigns", "/campaigns/{name}", "/campaigns/{name}/samples", "/campaigns/{name}/samples.csv",
         "/campaigns/{name}/tests", "/campaigns/{name}/tests/{test_id}", "/campaigns/{name}/tests/{test_id}/trace",
         "/campaigns/{name}/tests/{test_id}/photo.png", "/campaigns/{name}/tests/{test_id}/overlay.png", "/models"]


#: The routes without path or query parameters (no negative cases: nothing to break).
UNPARAMETERISED = ("/campaigns", "/models")


def test_the_schema_has_exactly_these_routes(api_schema):
    assert sorted(r.ok().path for r in api_schema.get_all_operations()) == sorted(PATHS)
    for path in UNPARAMETERISED:
        operation = api_schema[path]["GET"]
        assert not operation.path_parameters and not operation.query, path


# Hypothesis driven directly by each operation's strategy: schemathesis's own pytest loader
# (schemathesis.pytest.from_fixture) fails under pytest 9.2: tests/integrity/repro_schemathesis_from_fixture.py
@pytest.mark.filterwarnings("ignore:Using `httpx` with `starlette.testclient` is deprecated")
@pytest.mark.parametrize("path, mode", [(p, GenerationMode.POSITIVE) for p in PATHS]
                         # negative cases break parameters: only routes that have some
                         + [(p, GenerationMode.NEGATIVE) for p in PATHS if p not in UNPARAMETERISED],
                         ids=lambda v: v.value if isinstance(v, GenerationMode) else v)
def test_generated_requests_pass_every_check(api_schema, path, mode):
    operation = api_schema[path]["GET"]
    if mode is GenerationMode.NEGATIVE:
        assert operation.path_parameters or operation.query, f"{path} has no parameters to break"

    @given(case=operation.as_strategy(generation_mode=mode))
    @settings(max_examples=MAX_EXAMPLES, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    def check(case):
        case.call_and_validate(headers=AUTH)

    check()


EXPLICIT = [
    ("/campaigns", {}, {}),
    ("/models", {}, {}),
    *[(p, {"name": n}, {}) for n in ("tpu-a", "manual", "nope")
      for p in ("/campaigns/{name}", "/campaigns/{name}/samples", "/campaigns/{name}/samples.csv",
                "/campaigns/{name}/tests")],
    *[(p, {"name": "tpu-a", "test_id": t}, {}) for t in ("S01", "S01.1", "S02", "S02.1", "S03", "S03.1", "X01.1", "S09")
      for p in ("/campaigns/{name}/tests/{test_id}", "/campaigns/{name}/tests/{test_id}/trace",
                "/campaigns/{name}/tests/{test_id}/photo.png", "/campaigns/{name}/tests/{test_id}/overlay.png")],
    ("/campaigns/{name}/tests/{test_id}/trace", {"name": "tpu-a", "test_id": "S01.1"}, {"format": "csv"}),
    ("/campaigns/{name}/tests/{test_id}/trace", {"name": "manual", "test_id": "B01"}, {}),
]


@pytest.mark.filterwarnings("ignore:Using `httpx` with `starlette.testclient` is deprecated")
def test_real_names_pass_every_check(api_schema):
    seen = set()
    for path, params, query in EXPLICIT:
        case = api_schema[path]["GET"].Case(path_parameters=params, query=query)
        response = case.call_and_validate(headers=AUTH)
        seen.add(response.status_code)
    assert seen == {200, 403, 404, 409}  # the real names reach every kind of answer
