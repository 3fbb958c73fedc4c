"""The trainer service as users start it (`resem3d run trainer --port P`) and the CLI as users call
it (`resem3d train submit ... --wait`, `resem3d train predict`), over real processes."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import numpy as np

from resem3d.bus import free_loopback_endpoint
from resem3d.jobs.client import JobError, wait_until_up
from resem3d.trainer import cli

sys.path.insert(0, os.path.dirname(__file__))
from test_api_trainer import TINY  # noqa: E402  (same folder)


def test_run_service_train_and_predict_with_the_cli(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "RESEM3D_RERUN": "0", "RESEM3D_BUS_CONNECT": free_loopback_endpoint(),
           "RESEM3D_BUS_LISTEN": ""}
    proc = subprocess.Popen([sys.executable, "-m", "resem3d.cli", "run", "trainer", "--port", str(port),
                             "--set", f"data_dir={tmp_path / 'data'}"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    url = f"http://127.0.0.1:{port}"
    try:
        try:
            wait_until_up(url, "trainer", timeout_s=60, process=proc)
        except JobError as exc:
            raise AssertionError(f"{exc}: {proc.stderr.read().decode()[-3000:]}") from None
        sets = [f"--set={k}={json.dumps(v)}" for k, v in TINY.items() if k not in ("method", "seed", "label_fraction")]
        out = tmp_path / "result"
        code = cli.main(["submit", "--method", "semi", "--label-fraction", "0.5", "--seed", "0", *sets,
                         "--wait", "--out", str(out), "--url", url])
        err = capsys.readouterr().err
        assert code == 0, err
        job_id = next(line.split()[2] for line in err.splitlines() if line.startswith("submitted job"))
        assert (out / "checkpoints" / "last.pt").is_file() and (out / "metrics.json").is_file()
        cloud = np.random.default_rng(1).uniform(-2, 2, (3000, 3)).astype(np.float32)
        np.save(tmp_path / "cloud.npy", cloud)
        code = cli.main(["predict", str(tmp_path / "cloud.npy"), "the largest box", "--checkpoint", job_id,
                         "--out", str(tmp_path / "mask.npy"), "--url", url])
        assert code == 0, capsys.readouterr().err
        assert np.load(tmp_path / "mask.npy").shape == (3000,)
        code = cli.main(["submit", "--label-fraction", "-1", "--url", url])
        assert code == 1 and "label_fraction" in capsys.readouterr().err
    finally:
        proc.terminate()
        try:
            proc.wait(60)  # on a loaded machine loading torch (dlopen holds the GIL) can delay the stop
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode == 0
