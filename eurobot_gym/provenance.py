"""What a result depends on: package versions, file hashes and a fingerprint of the project's code.

Training runs and evaluations record these next to their outputs (``versions.json``,
``manifest.json``), so a figure can be traced to the code, the packages and the
model file that produced it, and a resumed run can refuse to mix its episodes
with those of another set-up.
"""

from __future__ import annotations

import hashlib
import platform
from pathlib import Path

__all__ = ["PACKAGES", "versions", "sha256_file", "code_fingerprint"]

# the distributions whose versions change what a match or a training run does
PACKAGES = ("eurobot-gym", "numpy", "scipy", "numba", "torch", "gymnasium", "stable-baselines3", "sb3-contrib",
            "pymunk", "safetensors")

# the project's packages whose source decides an episode (the env, the stack, the policies)
_CODE_PACKAGES = ("nav_core", "eurobot_gym", "policies")


def versions() -> dict[str, str]:
    """Versions of the packages a run depends on (from the installed metadata, nothing imported)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version(), "machine": f"{platform.machine()} {platform.system()}"}
    for name in PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """The SHA-256 of a file's bytes, as hex (read in chunks: any size)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def code_fingerprint() -> str:
    """SHA-256 over the Python sources of nav_core, eurobot_gym and policies (paths and bytes, sorted).

    Two installs with the same fingerprint play the same episodes for the same
    seeds and package versions; a changed line anywhere in the env, the stack
    or the policies changes it.
    """
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for package in _CODE_PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode("utf-8") + b"\0")
            h.update(path.read_bytes() + b"\0")
    return h.hexdigest()
