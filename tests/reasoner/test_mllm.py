"""MLLM backends: OpenAI-compatible client against a local server, replay, oracle."""

import base64
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from resem3d.reasoner.mllm import (CacheMiss, MaskGroundTruth, MLLMError, MLLMTimeout, OpenAIBackend,
                                   OpenAIConfig, OracleBackend, ReplayBackend, Request, SchemaError,
                                   encode_png, parse_json_answer, validate)
from resem3d.reasoner.mllm import schemas


class FakeChatServer:
    """A chat-completions endpoint on 127.0.0.1 that plays a script of answers."""

    def __init__(self):
        self.script = []          # list of (kind, value)
        self.model = None         # or a function: request body -> answer text
        self.requests = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def do_POST(self):
                length = int(self.headers.get("content-length", 0))
                body = json.loads(self.rfile.read(length))
                server.requests.append({"path": self.path, "body": body,
                                        "auth": self.headers.get("authorization")})
                if server.model is not None:
                    kind, value = "content", server.model(body)
                else:
                    kind, value = server.script.pop(0) if server.script else ("status", 500)
                if kind == "sleep":
                    time.sleep(value)
                    kind, value = "content", "{}"
                if kind == "status":
                    self.send_response(value)
                    if value == 429:
                        self.send_header("retry-after", "0")
                    self.end_headers()
                    self.wfile.write(b'{"error": "scripted"}')
                    return
                if kind == "raw":
                    payload = value.encode()
                else:
                    payload = json.dumps({"choices": [{"message": {"role": "assistant", "content": value}}]}).encode()
                self.send_response(200)
                self.send_header("content-type", "application/json")
                self.send_header("content-length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        self.thread.start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    s = FakeChatServer()
    yield s
    s.close()


def backend(server, **kw):
    cfg = dict(base_url=server.url, api_key="test-key", timeout_s=2.0, retries=2, backoff_s=0.0)
    cfg.update(kw)
    return OpenAIBackend(OpenAIConfig(**cfg), sleep=lambda s: None)


def refine_request(images=()):
    return Request(kind="refine", prompt="Which grid label covers the handle?", schema=schemas.REFINEMENT,
                   images=list(images))


def test_openai_answer_images_and_settings(server):
    server.script = [("content", '```json\n{"label": [3], "explanation": "the handle"}\n```')]
    img = np.zeros((4, 5, 3), np.uint8)
    img[1, 2] = (255, 0, 0)
    answer = backend(server, model="test-model").ask(refine_request([img]))
    assert answer == {"label": [3], "explanation": "the handle"}
    req = server.requests[0]
    assert req["path"] == "/v1/chat/completions" and req["auth"] == "Bearer test-key"
    body = req["body"]
    assert body["model"] == "test-model" and body["temperature"] == 0.0
    assert body["response_format"] == {"type": "json_object"}
    parts = body["messages"][1]["content"]
    assert parts[0]["type"] == "text" and "JSON schema" in parts[0]["text"]
    url = parts[1]["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    assert base64.b64decode(url.split(",", 1)[1]) == encode_png(img)


def test_openai_schema_violation_is_repaired(server):
    server.script = [("content", '{"label": "three"}'), ("content", '{"label": [3], "explanation": "ok"}')]
    assert backend(server).ask(refine_request())["label"] == [3]
    second = server.requests[1]["body"]["messages"]
    assert second[-2]["role"] == "assistant" and "not valid" in second[-1]["content"]


def test_openai_schema_violation_exhausts_retries(server):
    server.script = [("content", '{"label": [1]}')] * 3
    with pytest.raises(SchemaError) as info:
        backend(server).ask(refine_request())
    assert "explanation" in str(info.value) and "3 attempts" in str(info.value)


def test_openai_malformed_answers(server):
    server.script = [("raw", "not json at all"), ("raw", '{"choices": []}'), ("content", "no json here")]
    with pytest.raises(MLLMError) as info:
        backend(server).ask(refine_request())
    assert "no JSON" in str(info.value)
    assert len(server.requests) == 3


def test_openai_retries_server_errors_then_succeeds(server):
    server.script = [("status", 503), ("status", 429), ("content", '{"label": [], "explanation": "none"}')]
    assert backend(server).ask(refine_request())["label"] == []
    assert len(server.requests) == 3


def test_openai_client_errors_fail_at_once(server):
    server.script = [("status", 401)]
    with pytest.raises(MLLMError) as info:
        backend(server).ask(refine_request())
    assert "401" in str(info.value) and len(server.requests) == 1


def test_openai_timeout(server):
    server.script = [("sleep", 1.0), ("sleep", 1.0)]
    with pytest.raises(MLLMTimeout) as info:
        backend(server, timeout_s=0.2, retries=1).ask(refine_request())
    assert "within 0.2 s" in str(info.value)


def test_openai_unreachable_endpoint():
    b = OpenAIBackend(OpenAIConfig(base_url="http://127.0.0.1:9/v1", api_key="k", retries=1, backoff_s=0,
                                   timeout_s=1.0), sleep=lambda s: None)
    with pytest.raises(MLLMError) as info:
        b.ask(refine_request())
    assert "cannot reach" in str(info.value)


def test_openai_missing_settings(monkeypatch):
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with pytest.raises(MLLMError, match="no endpoint"):
        OpenAIBackend(OpenAIConfig())
    with pytest.raises(MLLMError, match="OPENAI_API_KEY"):
        OpenAIBackend(OpenAIConfig(base_url="http://127.0.0.1:1/v1"))
    monkeypatch.setenv("OPENAI_API_KEY", "from-env")
    OpenAIBackend(OpenAIConfig(base_url="http://127.0.0.1:1/v1")).close()


def test_replay_records_and_replays(tmp_path, server):
    server.script = [("content", '{"label": [2], "explanation": "x"}')]
    rec = ReplayBackend(tmp_path, backend(server), mode="record", namespace="m")
    img = np.full((3, 3, 3), 7, np.uint8)
    assert rec.ask(refine_request([img]))["label"] == [2]
    offline = ReplayBackend(tmp_path, mode="replay", namespace="m")
    assert offline.ask(refine_request([img]))["label"] == [2]
    assert len(server.requests) == 1 and offline.hits == 1
    other = np.full((3, 3, 3), 8, np.uint8)
    with pytest.raises(CacheMiss) as info:
        offline.ask(refine_request([other]))
    assert "refine" in str(info.value) and "handle" in str(info.value)
    with pytest.raises(CacheMiss):
        ReplayBackend(tmp_path, mode="replay", namespace="other").ask(refine_request([img]))
    with pytest.raises(MLLMError):
        ReplayBackend(tmp_path, mode="record")


def test_schema_validator():
    s = schemas.extraction(["mug/handle"])
    validate({"mug/handle": [1]}, s)
    for bad in ({}, {"mug/handle": [1.5]}, {"mug/handle": [1], "x": []}, {"mug/handle": "1"}):
        with pytest.raises(SchemaError):
            validate(bad, s)
    assert parse_json_answer('Sure! {"a": 1} hope that helps') == {"a": 1}


def _disk(h, w, cx, cy, r):
    yy, xx = np.mgrid[:h, :w]
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r


def test_oracle_extraction_with_masks_and_positions():
    h, w = 60, 80
    handle = _disk(h, w, 60, 30, 6)
    body = _disk(h, w, 35, 30, 15)
    gt = MaskGroundTruth({("mug", "handle", ""): handle, ("mug", "", ""): handle | body})
    oracle = OracleBackend(gt)
    q = [{"id": "mug/handle", "object": "mug", "part": "handle"}, {"id": "pen/body", "object": "pen", "part": ""}]
    req = Request(kind="extract", prompt="...", schema=schemas.extraction(["mug/handle", "pen/body"]),
                  inputs={"frame_id": "f", "queries": q, "labels": {"1": [35, 30], "2": [60, 30]}},
                  attachments={"label_mask/1": body, "label_mask/2": handle})
    assert oracle.ask(req) == {"mug/handle": [2], "pen/body": []}
    req.attachments = {}
    assert oracle.ask(req) == {"mug/handle": [2], "pen/body": []}


def grid_refine_request(obj, part, region):
    """A refinement request over a part whose bbox is [40, 80) x [10, 50): 40x40 px -> canvas
    600x600 at offset (20, 20), scale 40/600; 16 cells."""
    aff = {"left": 40, "top": 10, "scale_x": 40 / 600, "scale_y": 40 / 600, "offset_x": 20, "offset_y": 20}
    cells = {str(i + 1): [80 + 160 * (i % 4), 80 + 160 * (i // 4)] for i in range(16)}
    return Request(kind="refine", prompt="...", schema=schemas.REFINEMENT,
                   inputs={"frame_id": "f", "object": obj, "part": part, "region": region,
                           "cells": cells, "affine": aff, "cell_size": 160})


def test_oracle_refinement_picks_the_cell_over_the_region():
    region = np.zeros((100, 100), bool)
    region[10:20, 60:80] = True          # top right of the part's bbox
    gt = MaskGroundTruth({("toaster", "lever", "top"): region})
    answer = OracleBackend(gt).ask(grid_refine_request("toaster", "lever", "top"))
    # region x 60..80 -> canvas 320..620 (cols 2,3), y 10..20 -> canvas 20..170 (row 0 mostly)
    assert answer["label"][0] in (3, 4)


@pytest.mark.parametrize("rows, cols, expect_label", [((45, 48), (81, 84), True),     # just off the mask: nearest
                                                       ((80, 90), (90, 95), False)])  # far off: the mask missed it
def test_oracle_refinement_of_a_region_off_the_mask(rows, cols, expect_label):
    region = np.zeros((100, 100), bool)
    region[rows[0]:rows[1], cols[0]:cols[1]] = True
    gt = MaskGroundTruth({("dropper", "", "tip"): region})
    answer = OracleBackend(gt).ask(grid_refine_request("dropper", "", "tip"))
    if expect_label:
        assert answer["label"] == [16], answer              # the bottom right cell, nearest the region
    else:
        assert answer["label"] == [] and "off this mask" in answer["explanation"], answer


MODULE_OF_TITLE = {"TaskPlanner": "task_planner", "ConstraintExtraction": "constraint_extraction",
                   "ConstraintRefinement": "constraint_refinement", "PreconditionsBuilding": "preconditions_building",
                   "CostFunctionBuilding": "cost_function_building", "SubtaskExecution": "subtask_execution",
                   "PostconditionsBuilding": "postconditions_building"}


def template_model(body):
    """A 'language model' that reads the rendered prompt (not the structured inputs) and
    answers as the template planner would."""
    import re

    from resem3d.reasoner.planner import TemplateBackend

    text = body["messages"][1]["content"][0]["text"]
    kind = MODULE_OF_TITLE[text.split()[1]]
    instruction = re.findall(r"^Instruction: (.*)$", text, re.M)[-1]     # the last one: not the example's
    inputs = {"instruction": instruction}
    m = re.search(r"^Subtask (\d+): (.*)$", text, re.M)
    if m:
        inputs.update(subtask_index=int(m.group(1)), subtask=m.group(2))
    answer = TemplateBackend().ask(Request(kind=kind, prompt="", schema={}, inputs=inputs))
    return "Here is the answer:\n```json\n" + json.dumps(answer) + "\n```"


def test_the_seven_modules_over_an_openai_endpoint_then_offline(server, tmp_path):
    from resem3d.reasoner.modules import TaskModules
    from resem3d.reasoner.planner import TemplateBackend

    instruction = "Put the test tube into the rack."
    server.model = template_model
    live = ReplayBackend(tmp_path, backend(server), mode="record", namespace="gpt")
    plan = TaskModules(live).plan(instruction)
    expected = TaskModules(TemplateBackend()).plan(instruction)
    assert plan.to_dict()["subtasks"] == expected.to_dict()["subtasks"]
    kinds = {r["body"]["messages"][1]["content"][0]["text"].split()[1] for r in server.requests}
    assert kinds == set(MODULE_OF_TITLE)
    calls = len(server.requests)
    offline = ReplayBackend(tmp_path, mode="replay", namespace="gpt")
    again = TaskModules(offline).plan(instruction)
    assert again.to_dict() == {**plan.to_dict(), "backend": again.backend}
    assert len(server.requests) == calls and offline.hits == calls
    with pytest.raises(Exception, match="no recorded answer"):
        TaskModules(offline).plan("Open the drawer.")


def test_oracle_prefers_a_label_drawn_on_the_part_over_a_big_covering_mask():
    h, w = 60, 80
    mug = _disk(h, w, 30, 30, 8)
    table = np.ones((h, w), bool)             # a merged mask over everything, drawn off the mug
    own = mug.copy()
    own[30:, :] = False                       # the mug's upper half, drawn on the mug
    gt = MaskGroundTruth({("mug", "", ""): mug})
    req = Request(kind="extract", prompt="", schema=schemas.extraction(["mug/body"]),
                  inputs={"frame_id": "f", "queries": [{"id": "mug/body", "object": "mug", "part": ""}],
                          "labels": {"1": [70, 50], "2": [30, 25]}},
                  attachments={"label_mask/1": table, "label_mask/2": own})
    assert OracleBackend(gt).ask(req) == {"mug/body": [2]}
    req.attachments = {"label_mask/1": table}          # only the big one, and it is drawn off the mug
    req.inputs["labels"] = {"1": [70, 50]}
    assert OracleBackend(gt).ask(req) == {"mug/body": []}


def test_oracle_gives_every_piece_of_a_split_object_for_a_region():
    h, w = 60, 80
    tube = np.zeros((h, w), bool)
    tube[10:50, 35:45] = True
    body, rim = tube.copy(), tube.copy()
    body[10:20] = False                       # the segmenter split the tube: its body ...
    rim[20:] = False                          # ... and its rim
    table = ~tube                             # drawn off the tube
    gt = MaskGroundTruth({("test_tube", "", ""): tube})
    q = {"id": "test_tube/opening", "object": "test_tube", "part": "", "region": "opening"}
    req = Request(kind="extract", prompt="", schema=schemas.extraction(["test_tube/opening"]),
                  inputs={"frame_id": "f", "queries": [dict(q, mode="positional")],
                          "labels": {"1": [40, 35], "2": [40, 15], "3": [10, 10]}},
                  attachments={"label_mask/1": body, "label_mask/2": rim, "label_mask/3": table})
    assert OracleBackend(gt).ask(req) == {"test_tube/opening": [1, 2]}
    req.inputs["queries"] = [dict(q, mode="geometric")]          # a tool's end: on the whole tool too
    assert OracleBackend(gt).ask(req) == {"test_tube/opening": [1, 2]}
    req.inputs["queries"] = [dict(q, mode="none")]               # a part point: the best piece only
    assert OracleBackend(gt).ask(req) == {"test_tube/opening": [1]}
