"""Reproducer: schemathesis 4.32.5's pytest loader fails under pytest 9.2 (why test_schemathesis.py drives
hypothesis itself).  Run it on its own, in a clean process:

    .venv/bin/python -m pytest -q -p no:cacheprovider tests/integrity/repro_schemathesis_from_fixture.py

With pytest 9.2.0 and schemathesis 4.32.5 ``test_api`` fails with ``AttributeError: 'Function' object has no
attribute '_nodeid'`` before any request is made.  (Not collected by the suite: the name does not start with
``test_``.)
"""
import pytest
import schemathesis
from fastapi import FastAPI

app = FastAPI()


@app.get("/items/{item_id}")
def item(item_id: int) -> dict:
    return {"id": item_id}


@pytest.fixture
def api_schema():
    return schemathesis.openapi.from_asgi("/openapi.json", app)


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
def test_api(case):
    case.call_and_validate()
