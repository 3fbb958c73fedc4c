"""The reconstruction service as users start it (`resem3d run reconstruction --port P`) and the
CLI as users call it (`resem3d recon submit FRAME.png --wait`), over real processes."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import cv2
import numpy as np

from resem3d.bus import free_loopback_endpoint
from resem3d.jobs.client import JobError, wait_until_up
from resem3d.reconstruction import cli

sys.path.insert(0, os.path.dirname(__file__))
from test_api_recon import looking_down_frame, png  # noqa: E402  (same folder)


def test_run_service_and_submit_with_the_cli(tmp_path, capsys):
    rgb, depth, labels, k = looking_down_frame()
    frame = tmp_path / "frame.png"
    frame.write_bytes(png(rgb))
    (tmp_path / "frame_depth.png").write_bytes(png(np.round(depth * 1000).astype(np.uint16)))
    (tmp_path / "frame_intrinsics.json").write_text(json.dumps(k))
    cv2.imwrite(str(tmp_path / "labels.png"), labels.astype(np.uint16))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "RESEM3D_RERUN": "0", "RESEM3D_BUS_CONNECT": free_loopback_endpoint(),
           "RESEM3D_BUS_LISTEN": ""}
    proc = subprocess.Popen([sys.executable, "-m", "resem3d.cli", "run", "reconstruction", "--host", "127.0.0.1",
                             "--port", str(port), "--set", f"data_dir={tmp_path / 'data'}"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    url = f"http://127.0.0.1:{port}"
    try:
        try:
            wait_until_up(url, "reconstruction", timeout_s=60, process=proc)
        except JobError as exc:
            raise AssertionError(f"{exc}: {proc.stderr.read().decode()[-3000:]}") from None
        options = json.dumps({"segmenter": "ground_truth", "population": 8, "iterations": 2, "episodes": 1,
                              "executor": "inline"})
        out = tmp_path / "result"
        code = cli.main(["submit", str(frame), "--labels", str(tmp_path / "labels.png"), "--options", options,
                         "--wait", "--out", str(out), "--url", url])
        assert code == 0, capsys.readouterr().err
        scene = json.loads((out / "scene.json").read_text())
        assert len(scene["objects"]) == 2
        assert (out / "scene.glb").stat().st_size > 0
        # The service refuses a bad job with its message and keeps running.
        code = cli.main(["submit", str(frame), "--options", '{"method": "nope"}', "--url", url])
        assert code == 1 and "method" in capsys.readouterr().err
        assert cli.main(["list", "--url", url]) == 0
        assert "1 of 1 job(s)" in capsys.readouterr().out
    finally:
        proc.terminate()
        proc.wait(10)
    assert proc.returncode == 0


def test_cli_says_what_is_missing(tmp_path, capsys):
    (tmp_path / "lonely.png").write_bytes(b"x")
    assert cli.main(["submit", str(tmp_path / "lonely.png"), "--url", "http://127.0.0.1:9"]) == 2
    assert "no intrinsics" in capsys.readouterr().err
    assert cli.main(["status", "abc", "--url", "http://127.0.0.1:9"]) == 1
    assert "cannot reach" in capsys.readouterr().err
