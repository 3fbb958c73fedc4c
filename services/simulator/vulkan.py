"""Point the Vulkan loader at the project's software driver before SAPIEN loads.

SAPIEN 3.0.3 renders on CPU only with a newer lavapipe than Debian 12 ships
(see /work/shared/PLATFORM.md); ``scripts/setup_vulkan.sh`` extracts Mesa 25's
lavapipe from bookworm-backports into ``<repo>/.cache/vulkan`` and writes
``lvp_icd.json`` there. :func:`configure` sets ``VK_ICD_FILENAMES`` to that file
and ``MESA_SHADER_CACHE_DIR`` to a project folder (Mesa would otherwise write
into the home directory). It must run before ``import sapien``; calling it after
has no effect on a driver already loaded, so it warns.

Search order for the ICD file: the ``icd`` argument, ``$RESEM3D_VULKAN_ICD``,
``$RESEM3D_VULKAN_DIR/lvp_icd.json``, ``<repo>/.cache/vulkan/lvp_icd.json``.
An explicit ``VK_ICD_FILENAMES`` already in the environment is kept.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from pathlib import Path

log = logging.getLogger("resem3d.simulator.vulkan")

REPO_ROOT = Path(__file__).resolve().parents[2]
SETUP_SCRIPT = REPO_ROOT / "scripts" / "setup_vulkan.sh"


class VulkanMissing(RuntimeError):
    """No usable software Vulkan driver was found."""


def _candidates(icd: str | os.PathLike | None) -> list[Path]:
    out: list[Path] = []
    if icd:
        out.append(Path(icd))
    if os.environ.get("RESEM3D_VULKAN_ICD"):
        out.append(Path(os.environ["RESEM3D_VULKAN_ICD"]))
    if os.environ.get("RESEM3D_VULKAN_DIR"):
        out.append(Path(os.environ["RESEM3D_VULKAN_DIR"]) / "lvp_icd.json")
    out.append(REPO_ROOT / ".cache" / "vulkan" / "lvp_icd.json")
    return out


def _valid(path: Path) -> bool:
    try:
        lib = json.loads(path.read_text())["ICD"]["library_path"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return Path(lib).is_file()


def find_icd(icd: str | os.PathLike | None = None) -> Path | None:
    for path in _candidates(icd):
        if path.is_file() and _valid(path):
            return path
    return None


def configure(icd: str | os.PathLike | None = None, *, required: bool = True) -> Path | None:
    """Set VK_ICD_FILENAMES and MESA_SHADER_CACHE_DIR; return the ICD file used.

    Raises VulkanMissing (naming the setup script) when no driver is found and
    `required`; returns None otherwise.
    """
    cache = REPO_ROOT / ".cache" / "mesa_shader_cache"
    cache.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("MESA_SHADER_CACHE_DIR", str(cache))
    existing = os.environ.get("VK_ICD_FILENAMES")
    if existing and icd is None and all(Path(p).is_file() for p in existing.split(os.pathsep)):
        return Path(existing.split(os.pathsep)[0])
    found = find_icd(icd)
    if found is None:
        if required:
            raise VulkanMissing(
                "no software Vulkan driver for SAPIEN rendering: run `bash "
                f"{SETUP_SCRIPT}` (as root the first time; it installs mesa-vulkan-drivers "
                "and extracts Mesa 25's lavapipe into .cache/vulkan), or set RESEM3D_VULKAN_ICD "
                "to an ICD json. Looked in: " + ", ".join(str(p) for p in _candidates(icd)))
        return None
    if "sapien" in sys.modules and os.environ.get("VK_ICD_FILENAMES") != str(found):
        log.warning("sapien was imported before vulkan.configure(); the driver setting may not apply")
    os.environ["VK_ICD_FILENAMES"] = str(found)
    return found
