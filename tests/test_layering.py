"""The one-way import layering of ARCHITECTURE.md, checked on the source and at run time.

train, evaluate -> policies -> eurobot_gym -> nav_core; nav_core imports
nothing of the project and no simulation, rendering or learning library.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("nav_core", "eurobot_gym", "policies", "train", "evaluate")
HEAVY = ("gymnasium", "pymunk", "pygame", "torch", "stable_baselines3", "sb3_contrib", "matplotlib")

FORBIDDEN = {
    "nav_core": ("eurobot_gym", "policies", "train", "evaluate") + HEAVY,
    "eurobot_gym": ("policies", "train", "evaluate", "torch", "stable_baselines3", "sb3_contrib"),
    "policies": ("train", "evaluate"),
    "train": ("evaluate",),
    "evaluate": (),
}
# libraries that only one corner of a package may import: module prefix allowed
CONFINED = {
    "pymunk": ("eurobot_gym.world",),
    "pygame": ("eurobot_gym.render",),
    "pettingzoo": ("eurobot_gym.parallel",),
    "ray": ("eurobot_gym.rllib", "policies.rllib", "train.rllib_backend", "eurobot_gym.ray_cluster", "evaluate.ray_backend"),
}


def module_imports(path: Path, module: str) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the containing package
                package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
                base = package[: len(package) - (node.level - 1)]
                found.add(".".join(base + ([node.module] if node.module else [])))
            elif node.module:
                found.add(node.module)
    return found


def all_modules():
    for package in PROJECT:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield package, ".".join(parts), path


def test_every_package_exists():
    for package in PROJECT:
        assert (ROOT / package / "__init__.py").is_file(), package


@pytest.mark.parametrize("package,module,path", list(all_modules()), ids=lambda v: str(v) if isinstance(v, str) else "")
def test_imports_respect_layers(package, module, path):
    for name in module_imports(path, module):
        top = name.split(".")[0]
        assert top not in FORBIDDEN[package], f"{module} imports {name}: {package} may not import {top}"
        if top in CONFINED:
            assert module.startswith(CONFINED[top]), f"{module} imports {top}, reserved to {CONFINED[top]}"


def test_importing_nav_core_loads_no_heavy_library():
    code = (
        "import sys, nav_core, nav_core.params, nav_core.map_io, nav_core.laser, nav_core.raycast\n"
        f"bad = [m for m in {HEAVY + PROJECT[1:]!r} if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_checker_sees_absolute_and_relative_imports(tmp_path):
    f = tmp_path / "mod.py"
    f.write_text("import torch.nn\nfrom ..eurobot_gym import rules\nfrom . import grid\nfrom gymnasium import spaces\n")
    found = module_imports(f, "nav_core.sub.mod")
    assert {"torch.nn", "nav_core.eurobot_gym", "nav_core.sub", "gymnasium"} <= found
