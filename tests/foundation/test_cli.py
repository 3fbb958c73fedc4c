import subprocess
import sys

from resem3d import cli


def test_unknown_service_and_benchmark_are_refused(capsys):
    assert cli.main(["run", "nothing"]) == 2
    assert "unknown service 'nothing'" in capsys.readouterr().err
    assert cli.main(["bench", "nothing"]) == 2
    assert "usage: resem3d bench" in capsys.readouterr().err


def test_compose_check_passes():
    assert cli.main(["compose", "--check"]) == 0


def test_console_script_is_installed():
    proc = subprocess.run([sys.executable, "-m", "resem3d.cli", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "resem3d up" in proc.stdout


def test_transport_benchmark_runs_and_writes_json(tmp_path):
    out = tmp_path / "transport.json"
    proc = subprocess.run([sys.executable, "-m", "resem3d.cli", "bench", "transport", "--seconds", "1",
                           "--blocks", "1", "--width", "64", "--height", "48", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    import json

    result = json.loads(out.read_text())
    assert result["bench"] == "transport" and result["lost"] == 0 and result["raw_lost"] == 0
    for key in ("fps", "p50_ms", "p99_ms", "raw_p50_ms", "raw_p99_ms", "overhead_p50_ratio", "commit", "date"):
        assert key in result


def test_run_starts_a_service_by_name(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "resem3d.cli", "run", "router", "--set", "listen=nonsense"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "router: bad configuration: [bus] connect/listen = 'nonsense' is not valid" in proc.stderr
