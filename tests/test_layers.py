"""The layers of docs/architecture.md hold: no module imports from a layer above it.

Every module of ``adaptive_slam/``, ``modules/`` (installed as ``adaptive_slam.modules``) and
``trainers/`` (``adaptive_slam.trainers``) is parsed (``ast``, so imports inside functions and
under ``TYPE_CHECKING`` count too) and each of its ``adaptive_slam`` imports is checked against
:data:`LAYERS`: a module may import its own package and any package of a lower layer, never a
package of its own layer (siblings stay independent) nor of a higher one. ``modules/`` imports
neither Hydra nor OmegaConf (plain ``nn.Module``s), and Hydra is imported only from the trainers,
the application layer and the command line. A package that is in no layer fails the test: place
it in :data:`LAYERS` and in docs/architecture.md.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Bottom to top. A name is a subpackage or a top-level module of ``adaptive_slam``; the
#: package root itself (``adaptive_slam/__init__.py``, the version) is below everything.
LAYERS: list[set[str]] = [
    {"errors"},
    {"atomic", "paths", "config_build", "conf_files", "pipeline"},
    {"geometry"},
    {"datasets", "metrics"},
    {"sim"},
    {"icp2d", "lidar"},
    {"slam2d", "lio"},
    {"envs", "modules"},
    {"trainers"},
    {"apps"},
    {"cli"},
    {"__main__"},
]
RANK = {name: k for k, layer in enumerate(LAYERS) for name in layer}
ROOT_PACKAGE = "adaptive_slam"
#: Source folders and the import name each installs as.
SOURCES = {"adaptive_slam": "adaptive_slam", "modules": "adaptive_slam.modules"}
SOURCES["trainers"] = "adaptive_slam.trainers"
#: Third-party roots a package must not import, by package.
FORBIDDEN_THIRD_PARTY = {"modules": {"hydra", "omegaconf"}}
#: Known upward imports, each with the reason it is still there; an entry that is no longer
#: needed fails the test, so the list only shrinks.
KNOWN: dict[tuple[str, str], str] = {
    ("adaptive_slam.datasets.lio_sequence", "sim"): (
        "the LIO sequence reader uses sim.imu's ImuData/read_imu_csv and sim.lidar3d's "
        "LidarModel; the IMU CSV format and the sensor model belong below datasets"
    ),
}
#: Only these import Hydra.
HYDRA_USERS = {"trainers", "apps", "cli", "__main__"}


def unit_of(module: str) -> str | None:
    """The layer unit of a dotted ``adaptive_slam`` module name (``adaptive_slam.sim.track`` →
    ``sim``); ``""`` for the package root; ``None`` outside ``adaptive_slam``."""
    parts = module.split(".")
    if parts[0] != ROOT_PACKAGE:
        return None
    return parts[1] if len(parts) > 1 else ""


def imported_modules(source: str, module: str, is_package: bool) -> Iterator[tuple[int, str]]:
    """``(line, absolute module name)`` of every import in ``source`` (relative imports resolved
    against ``module``; ``from adaptive_slam import x`` yields ``adaptive_slam.x``)."""
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            yield node.lineno, base
            if base == ROOT_PACKAGE:  # ``from adaptive_slam import sim``: the names are packages
                for alias in node.names:
                    yield node.lineno, f"{base}.{alias.name}"


def violations(source: str, module: str, is_package: bool = False) -> list[str]:
    """What is wrong with the imports of ``module`` (its ``source``): one line per import that
    goes up or sideways a layer, or that a package may not make."""
    unit = unit_of(module)
    if unit is None:
        raise ValueError(f"{module} is not an adaptive_slam module")
    if unit == "":  # the package root holds the version only
        own_rank = -1
    elif unit not in RANK:
        return [f"{module}: package {unit!r} is in no layer of tests/test_layers.py LAYERS"]
    else:
        own_rank = RANK[unit]
    found: list[str] = []
    seen: set[tuple[int, str]] = set()
    for line, target in imported_modules(source, module, is_package):
        root = target.split(".")[0]
        if root in FORBIDDEN_THIRD_PARTY.get(unit, set()):
            found.append(f"{module}:{line} imports {target} ({unit}/ must not import {root})")
            continue
        if root == "hydra" and unit not in HYDRA_USERS:
            found.append(f"{module}:{line} imports {target} (Hydra only in {sorted(HYDRA_USERS)})")
            continue
        other = unit_of(target)
        if other is None or other == "" or other == unit:
            continue
        if other not in RANK:
            continue  # ``from adaptive_slam.x import name`` where name is an attribute
        if RANK[other] >= own_rank and (line, other) not in seen:
            seen.add((line, other))
            where = "above" if RANK[other] > own_rank else "beside"
            found.append(
                f"{module}:{line} imports {target}: {other} is a layer {where} {unit or 'root'}"
            )
    return found


def source_modules() -> Iterator[tuple[Path, str, bool]]:
    """``(file, module name, is package)`` of every module of the installed import root."""
    for folder, prefix in SOURCES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            yield path, ".".join([prefix, *parts]), path.name == "__init__.py"


def test_no_module_imports_from_a_layer_above_it() -> None:
    modules = list(source_modules())
    assert len(modules) > 50  # the walk found the tree
    found, used = [], set()
    for path, mod, pkg in modules:
        for v in violations(path.read_text(), mod, pkg):
            key = next(
                (k for k in KNOWN if k[0] == mod and f"imports adaptive_slam.{k[1]}" in v), None
            )
            if key is None:
                found.append(v)
            else:
                used.add(key)
    assert not found, "imports against the layers:\n" + "\n".join(found)
    stale = sorted(set(KNOWN) - used)
    assert not stale, f"KNOWN exceptions no longer needed (remove them): {stale}"


def test_every_package_is_in_a_layer() -> None:
    units = {unit_of(mod) for _, mod, _ in source_modules()} - {""}
    assert units <= set(RANK), f"not in LAYERS: {sorted(units - set(RANK))}"
    doc = (ROOT / "docs" / "architecture.md").read_text()
    missing = [u for u in sorted(units) if f"`{u}" not in doc]
    assert not missing, f"docs/architecture.md does not name {missing}"


@pytest.mark.parametrize(
    ("module", "source", "is_package", "expected"),
    [
        # upward, absolute and relative, at module level and inside a function
        ("adaptive_slam.icp2d.matchers", "from adaptive_slam.slam2d.filters import x\n", False, 1),
        ("adaptive_slam.icp2d.matchers", "from ..slam2d import filters\n", False, 1),
        ("adaptive_slam.icp2d", "from ..apps import race_laps\n", True, 1),
        ("adaptive_slam.icp2d.matchers", "from .. import slam2d\n", False, 1),
        ("adaptive_slam.sim.track", "def f():\n    import adaptive_slam.lidar.features\n", 0, 1),
        ("adaptive_slam.lidar.localizer", "from adaptive_slam import apps\n", False, 1),
        ("adaptive_slam.envs.race", "from adaptive_slam.trainers.ppo import Ppo\n", False, 1),
        ("adaptive_slam.apps.race_laps", "from adaptive_slam.cli import main\n", False, 1),
        # sideways: siblings of one layer stay independent
        ("adaptive_slam.lidar.localizer", "from adaptive_slam.icp2d import register\n", False, 1),
        ("adaptive_slam.modules.encoder", "from adaptive_slam.envs import race\n", False, 1),
        # modules/ is plain nn.Modules: no trainers, no Hydra, no OmegaConf
        ("adaptive_slam.modules.sac", "from adaptive_slam.trainers import builders\n", False, 1),
        ("adaptive_slam.modules.sac", "import hydra\n", False, 1),
        ("adaptive_slam.modules.sac", "from omegaconf import DictConfig\n", False, 1),
        ("adaptive_slam.envs.race", "from hydra.utils import instantiate\n", False, 1),
        # a package in no layer
        ("adaptive_slam.newthing.x", "import numpy\n", False, 1),
        # allowed: down, own package (absolute and relative), third party, the package root
        ("adaptive_slam.slam2d.run", "from adaptive_slam.icp2d import register\n", False, 0),
        ("adaptive_slam.slam2d.run", "from .config import SlamConfig\n", False, 0),
        ("adaptive_slam.slam2d.run", "from adaptive_slam.slam2d import config\n", False, 0),
        ("adaptive_slam.cli", "import adaptive_slam\nfrom adaptive_slam.apps import x\n", False, 0),
        ("adaptive_slam.trainers.ppo", "from adaptive_slam.modules import heads\n", False, 0),
        ("adaptive_slam.trainers.ppo", "import hydra\nimport torch\n", False, 0),
        ("adaptive_slam.apps.race_laps", "from adaptive_slam.lidar import localizer\n", False, 0),
    ],
)
def test_a_synthetic_import_is_judged(
    module: str, source: str, is_package: bool | int, expected: int
) -> None:
    found = violations(source, module, bool(is_package))
    assert len(found) == expected, found
