"""What a race-track world is made of: the section kinds, the triangle labels, the structure kinds
and :class:`WorldConfig` (the seed, the sections, the ground, the walls and the scenery density
per section kind) that :class:`~adaptive_slam.sim.track_world.TrackWorld` is built from."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.config_build import (
    NON_NEGATIVE,
    POSITIVE,
    UNIT,
    UNIT_OPEN_LOW,
    at_least,
    domains,
)
from adaptive_slam.errors import ConfigError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: The section kinds of a ``TrackWorld``.
SECTION_KINDS: tuple[str, ...] = ("walled", "open", "mixed")

#: Label of each triangle of ``TrackWorld.mesh`` (``TrackWorld.triangle_labels``).
LABELS: dict[str, int] = {
    "ground": 0,
    "wall": 1,
    "fence": 2,
    "pole": 3,
    "sign": 4,
    "grandstand": 5,
    "tree": 6,
    "light_tower": 7,
}

#: Structure kinds whose density per section kind ``StructureDensity`` sets.
STRUCTURE_KINDS: tuple[str, ...] = ("poles", "signs", "grandstands", "trees", "light_towers")


@domains(
    poles=NON_NEGATIVE,
    signs=NON_NEGATIVE,
    grandstands=NON_NEGATIVE,
    trees=NON_NEGATIVE,
    light_towers=NON_NEGATIVE,
)
@dataclass
class StructureDensity:
    """Expected number of structures per 100 m of section length, both sides together.

    Counts are Poisson-distributed. ``poles``: thin cylinders 0.1–0.3 m wide, 2–5 m tall;
    ``signs``: a 0.1–0.3 m post 2–5 m tall with a 1–3 m board at its top; ``grandstands``: stepped
    stands 20–60 m long, about 10 m deep, 5–15 m tall; ``trees``: a trunk and a conical crown,
    5–10 m tall; ``light_towers``: 20–30 m masts with a lamp head.
    """

    poles: float = 0.0
    signs: float = 0.0
    grandstands: float = 0.0
    trees: float = 0.0
    light_towers: float = 0.0


def _walled_density() -> StructureDensity:
    return StructureDensity(poles=3.0, signs=1.0, grandstands=0.3, trees=0.5, light_towers=0.3)


def _open_density() -> StructureDensity:
    # nothing near the track, but scenery in the far band (40–120 m): only a long range, fine
    # voxels or a wide search radius keep it — the trade-off of the racing paper's open fields
    return StructureDensity(poles=1.0, signs=0.3, grandstands=0.2, trees=3.0, light_towers=0.5)


def _mixed_density() -> StructureDensity:
    return StructureDensity(poles=1.5, signs=0.5, grandstands=0.15, trees=0.5, light_towers=0.2)


@domains(
    seed=NON_NEGATIVE,
    section_length_m=POSITIVE,
    p_walled=NON_NEGATIVE,
    p_open=NON_NEGATIVE,
    p_mixed=NON_NEGATIVE,
    wall_height_m=POSITIVE,
    wall_thickness_m=POSITIVE,
    wall_gap_min_m=NON_NEGATIVE,
    wall_gap_max_m=NON_NEGATIVE,
    catch_fence_prob=UNIT,
    fence_height_m=POSITIVE,
    fence_pole_spacing_m=POSITIVE,
    fence_pole_diameter_m=POSITIVE,
    near_band_m=NON_NEGATIVE,
    open_clear_min_m=NON_NEGATIVE,
    open_clear_max_m=NON_NEGATIVE,
    far_band_m=NON_NEGATIVE,
    runoff_width_m=NON_NEGATIVE,
    inner_clip_fraction=UNIT_OPEN_LOW,
    ground_resolution_m=POSITIVE,
    ground_undulation_m=NON_NEGATIVE,
    ground_wavelength_m=POSITIVE,
    ground_components=at_least(1),
    ground_roughness_m=NON_NEGATIVE,
    structure_jitter_m=NON_NEGATIVE,
)
@dataclass
class WorldConfig:
    """Parameters of a ``TrackWorld`` (lengths in metres, probabilities in [0, 1]).

    The loop is cut into ``round(length / section_length_m)`` equal sections whose kind is drawn
    with probabilities ``p_walled`` / ``p_open`` / ``p_mixed`` (normalised), or taken from
    ``sections`` (cycled) when given. A walled section has barriers on both sides and, with
    probability ``catch_fence_prob``, a catch fence behind the outer one (the outside of the
    loop); a mixed section has one barrier (side drawn) and maybe a fence behind it; an open side
    has nothing within its clear distance (drawn in ``open_clear_min_m``–``open_clear_max_m``
    from the track edge). Scenery keeps the clearance of whichever part of the track it is
    nearest to. The ground height is a sum of ``ground_components`` seeded sinusoids (wavelengths
    0.7–1.4 × ``ground_wavelength_m``, each of amplitude ``ground_undulation_m /
    sqrt(ground_components)``, so the sum spreads like one sinusoid of amplitude
    ``ground_undulation_m``) plus Gaussian per-vertex roughness; the run-off is clipped to
    ``inner_clip_fraction`` of the curvature radius on the inside of bends so the grid does not
    fold. Call ``validate`` (``TrackWorld.build`` does) to check the values.
    """

    seed: int = 0  # draws sections, walls, scenery, undulation and roughness
    section_length_m: float = 250.0  # target section length along the centre line
    p_walled: float = 0.4  # probability of a walled section
    p_open: float = 0.35  # probability of an open section
    p_mixed: float = 0.25  # probability of a section walled on one side only
    sections: list[str] | None = None  # explicit kinds ("walled"/"open"/"mixed"), cycled
    start_kind: str | None = "walled"  # kind of the first (start/finish) section when random
    wall_height_m: float = 1.0  # concrete barrier height above the ground
    wall_thickness_m: float = 0.5  # barrier thickness
    wall_gap_min_m: float = 0.0  # track edge → barrier face, drawn per section and side …
    wall_gap_max_m: float = 3.0  # … between these two
    catch_fence_prob: float = 0.7  # probability of a catch fence behind a section's outer wall
    fence_height_m: float = 4.0  # fence pole height above the ground
    fence_pole_spacing_m: float = 4.0  # distance between fence poles along the track
    fence_pole_diameter_m: float = 0.1  # fence pole width (square section)
    near_band_m: float = 30.0  # behind a wall, scenery stands within this band (from 1 m behind)
    open_clear_min_m: float = 40.0  # open side: track edge → first scenery, drawn per side …
    open_clear_max_m: float = 80.0  # … between these two
    far_band_m: float = 40.0  # open side: scenery stands within this band beyond the clear zone
    walled_density: StructureDensity = field(default_factory=_walled_density)  # per 100 m
    open_density: StructureDensity = field(default_factory=_open_density)  # per 100 m
    mixed_density: StructureDensity = field(default_factory=_mixed_density)  # per 100 m
    runoff_width_m: float = 100.0  # ground beyond each track edge (a LiDAR sees ground to here)
    inner_clip_fraction: float = 0.8  # inside a bend, run-off ≤ this × curvature radius
    ground_resolution_m: float = 1.0  # ground grid spacing along and across the track
    ground_undulation_m: float = 0.3  # amplitude of the smooth undulation
    ground_wavelength_m: float = 100.0  # mean wavelength of the undulation
    ground_components: int = 4  # number of sinusoids of the undulation
    ground_roughness_m: float = 0.005  # std of the random z offset of every ground vertex
    structure_jitter_m: float = 0.05  # per-lap std of structure positions (``perturbed``)

    def validate(self) -> None:
        """Raise ``ConfigError`` naming the first invalid key and its value."""
        positive = (
            "section_length_m",
            "wall_height_m",
            "wall_thickness_m",
            "fence_height_m",
            "fence_pole_spacing_m",
            "fence_pole_diameter_m",
            "ground_resolution_m",
            "ground_wavelength_m",
        )
        for key in positive:
            if not getattr(self, key) > 0:
                raise ConfigError(f"world.{key} must be positive, got {getattr(self, key)!r}")
        non_negative = (
            "p_walled",
            "p_open",
            "p_mixed",
            "wall_gap_min_m",
            "near_band_m",
            "open_clear_min_m",
            "far_band_m",
            "runoff_width_m",
            "ground_undulation_m",
            "ground_roughness_m",
            "structure_jitter_m",
        )
        for key in non_negative:
            if not getattr(self, key) >= 0:
                raise ConfigError(f"world.{key} must be non-negative, got {getattr(self, key)!r}")
        if self.wall_gap_max_m < self.wall_gap_min_m:
            raise ConfigError(f"world.wall_gap_max_m {self.wall_gap_max_m!r} < wall_gap_min_m")
        if self.open_clear_max_m < self.open_clear_min_m:
            raise ConfigError(
                f"world.open_clear_max_m {self.open_clear_max_m!r} < open_clear_min_m"
            )
        if not 0.0 <= self.catch_fence_prob <= 1.0:
            raise ConfigError(
                f"world.catch_fence_prob must be in [0, 1], got {self.catch_fence_prob}"
            )
        if not 0.0 < self.inner_clip_fraction <= 1.0:
            raise ConfigError(
                f"world.inner_clip_fraction must be in (0, 1], got {self.inner_clip_fraction}"
            )
        if self.ground_components < 1:
            raise ConfigError(f"world.ground_components must be ≥ 1, got {self.ground_components}")
        if self.sections is not None:
            if len(self.sections) == 0:
                raise ConfigError("world.sections must not be empty (use null for random kinds)")
            for kind in self.sections:
                if kind not in SECTION_KINDS:
                    raise ConfigError(
                        f"world.sections: unknown kind {kind!r}; expected one of {SECTION_KINDS}"
                    )
        if self.start_kind is not None and self.start_kind not in SECTION_KINDS:
            raise ConfigError(
                f"world.start_kind: unknown kind {self.start_kind!r}; expected one of "
                f"{SECTION_KINDS}"
            )
        if self.sections is None and self.p_walled + self.p_open + self.p_mixed <= 0:
            raise ConfigError("world.p_walled + p_open + p_mixed must be positive")
        for kind in SECTION_KINDS:
            density = getattr(self, f"{kind}_density")
            for name in STRUCTURE_KINDS:
                if not getattr(density, name) >= 0:
                    raise ConfigError(f"world.{kind}_density.{name} must be non-negative")

    def density(self, kind: str) -> StructureDensity:
        """The structure density of a section kind."""
        density: StructureDensity = getattr(self, f"{kind}_density")
        return density
