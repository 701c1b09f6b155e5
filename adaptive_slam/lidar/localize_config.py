"""The whole configuration of ``adaptive-slam localize`` (``conf/localize.yaml``), checked before
any work: every key and type, every numeric value against its domain, the front-end (the node
``conf/env/frontend/`` gives both ``localize`` and the race env of ``train``:
:func:`check_frontend`), the world and the drive."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from adaptive_slam.config_build import NON_NEGATIVE, at_least, domains
from adaptive_slam.errors import ConfigError
from adaptive_slam.lidar.localizer import PARAM_SPACE, FrontEndConfig
from adaptive_slam.lidar.race_scenario import ScenarioConfig, lidar_model
from adaptive_slam.lidar.registration import ENGINES


@domains(laps=at_least(1), seed=NON_NEGATIVE, max_scans=at_least(1))
@dataclass
class LocalizeCommandConfig:
    """``laps`` laps (seed ``seed``) of ``scenario`` localized with ``frontend``; ``max_scans``
    stops early (``None``: every scan); outputs go to ``out``, the prior map to ``map_cache``."""

    frontend: FrontEndConfig = field(default_factory=FrontEndConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    laps: int = 1
    seed: int = 0
    out: str = "outputs/localize"
    progress: bool = True
    max_scans: int | None = None
    stop_lap_on_failure: bool = True
    map_cache: str | None = None

    def __post_init__(self) -> None:
        check_frontend(self.frontend, "frontend")
        lidar_model(self.scenario.sensor)  # ConfigError naming the sensor
        self.scenario.world.validate()
        self.scenario.drive.validate()


def check_frontend(frontend: FrontEndConfig, prefix: str) -> None:
    """Raise :class:`ConfigError` naming ``<prefix>.<key>`` for a front-end configuration the
    localizer would refuse later: a registration engine not in
    :data:`~adaptive_slam.lidar.registration.ENGINES` (the motion prior is checked by
    ``FrontEndConfig`` itself), a parameter not in
    :data:`~adaptive_slam.lidar.localizer.PARAM_SPACE`, not a finite number, or a fractional
    value of an integer parameter."""
    if frontend.engine not in ENGINES:
        raise ConfigError(f"{prefix}.engine={frontend.engine!r}: use one of {', '.join(ENGINES)}")
    specs = {s.name: s for s in PARAM_SPACE}
    for name, value in frontend.params.items():
        key = f"{prefix}.params.{name}"
        if name not in specs:
            raise ConfigError(f"unknown config key {key!r}; valid keys: {', '.join(specs)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: {value!r} is out of range; it must be a finite number")
        if specs[name].integer and float(value) != int(value):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
