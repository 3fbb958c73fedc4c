"""Schemathesis against both job services' OpenAPI schemas: generated requests, never a 5xx.

Each service's real app (its parser, its routes and the shared job routes, with the request
bodies the services declare) over a fresh SQLite store. No worker runs, so an accepted job
stays queued, which is all the API needs. Every operation gets `EXAMPLES` generated
requests, derandomized so that a failure reproduces; schemathesis's pytest plugin is not
used (it does not run under this pytest), its case strategies are driven by hypothesis here.
"""

from __future__ import annotations

import pytest

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402

EXAMPLES = 25


class _NoBus:
    def put(self, *_args, **_kw):
        pass


def _schema(service_cls, config_cls, folder):
    app = service_cls(config_cls(data_dir=folder, worker=False), _NoBus()).build_app()
    return schemathesis.openapi.from_asgi("/openapi.json", app)


def _no_5xx(schema) -> dict[str, list[int]]:
    seen: dict[str, list[int]] = {}
    for result in schema.get_all_operations():
        op = result.ok()
        name = f"{op.method.upper()} {op.path}"
        codes = seen.setdefault(name, [])

        @given(case=op.as_strategy())
        @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                  suppress_health_check=list(HealthCheck))
        def call(case):
            response = case.call()
            codes.append(response.status_code)
            assert response.status_code < 500, (name, case.formatted_path, response.status_code,
                                                response.text[:500])

        call()
    return seen


def test_reconstruction_api_never_answers_5xx(tmp_path):
    from resem3d.reconstruction.service import ReconstructionConfig, ReconstructionService

    seen = _no_5xx(_schema(ReconstructionService, ReconstructionConfig, tmp_path))
    assert "POST /v1/jobs" in seen and "GET /v1/jobs/{job_id}" in seen
    assert any(400 <= c < 500 for c in seen["POST /v1/jobs"])   # generated bodies reach the parser


def test_trainer_api_never_answers_5xx(tmp_path):
    pytest.importorskip("torch")
    from resem3d.trainer.service import TrainerConfig, TrainerService

    seen = _no_5xx(_schema(TrainerService, TrainerConfig, tmp_path))
    assert "POST /v1/predict" in seen and "POST /v1/jobs" in seen
    assert set(seen["POST /v1/predict"]) - {415}                 # multipart bodies, not only refusals
