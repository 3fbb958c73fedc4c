import subprocess
import sys


def test_services_save_into_one_recording(tmp_path):
    code = ("from resem3d import viz; import rerun as rr, numpy as np; import sys;"
            "viz.init(sys.argv[1], enabled=True); rr.log('p', rr.Points3D(np.zeros((3, 3))))")
    env = {"RESEM3D_RECORDING_ID": "rec1", "RESEM3D_RUNS_DIR": str(tmp_path), "PATH": "/usr/bin:/bin"}
    for name in ("a", "b"):
        proc = subprocess.run([sys.executable, "-c", code, name], env=env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
    files = sorted(p.name for p in (tmp_path / "rec1").iterdir())
    assert files == ["a.rrd", "b.rrd"]
    assert all((tmp_path / "rec1" / f).stat().st_size > 100 for f in files)


def test_rerun_can_be_turned_off(monkeypatch):
    from resem3d import viz

    monkeypatch.setenv("RESEM3D_RERUN", "0")
    assert viz.init("x") is None
