import json

import pytest

from resem3d.simulator import vulkan


def test_missing_driver_names_the_setup_script(tmp_path, monkeypatch):
    monkeypatch.delenv("VK_ICD_FILENAMES", raising=False)
    monkeypatch.delenv("RESEM3D_VULKAN_ICD", raising=False)
    monkeypatch.setenv("RESEM3D_VULKAN_DIR", str(tmp_path))
    monkeypatch.setattr(vulkan, "REPO_ROOT", tmp_path)
    with pytest.raises(vulkan.VulkanMissing, match="setup_vulkan.sh"):
        vulkan.configure()
    assert vulkan.configure(required=False) is None


def test_icd_from_directory(tmp_path, monkeypatch):
    lib = tmp_path / "libvulkan_lvp.so"
    lib.write_bytes(b"")
    (tmp_path / "lvp_icd.json").write_text(json.dumps({"ICD": {"library_path": str(lib)}}))
    monkeypatch.delenv("VK_ICD_FILENAMES", raising=False)
    monkeypatch.delenv("RESEM3D_VULKAN_ICD", raising=False)
    monkeypatch.setenv("RESEM3D_VULKAN_DIR", str(tmp_path))
    found = vulkan.configure()
    assert found == tmp_path / "lvp_icd.json"
    import os

    assert os.environ["VK_ICD_FILENAMES"] == str(found)
    assert os.environ["MESA_SHADER_CACHE_DIR"]
