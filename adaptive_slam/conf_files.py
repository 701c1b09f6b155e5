"""The option files of the config groups shipped in ``adaptive_slam.conf``, read with
importlib.resources (so the listing is the installed package's, not a hard-coded one)."""

from __future__ import annotations

from importlib import resources


def group_options(group: str) -> list[str]:
    """The options of the config group ``group`` (a folder of ``conf/``, e.g. ``frontend`` or
    ``hydra/launcher``): the names of its YAML files, sorted; ``[]`` when there is no such
    folder. Options that only the ConfigStore holds (the schema nodes) are not files, so they are
    not listed."""
    folder = resources.files("adaptive_slam.conf").joinpath(*group.split("/"))
    if not folder.is_dir():
        return []
    return sorted(
        entry.name.removesuffix(".yaml")
        for entry in folder.iterdir()
        if entry.is_file() and entry.name.endswith(".yaml")
    )
