"""The dataset and simulator configs shipped with the package (``gtsam_rsvio/configs/*.yaml``).

They are package data, so a wheel holds them and ``--config sim_images`` works after
``pip install .``; the repository's top-level ``configs/`` is a link to this folder.
:func:`config_path` is the one way to find a config by name; this module imports nothing heavy,
so ``--help`` can list :func:`config_names`.
"""

from __future__ import annotations

from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parent


def config_names() -> list[str]:
    """The names of the shipped configs (``euroc``, ``sim_images``, ...), sorted."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def config_path(name: str) -> Path:
    """The shipped config ``name``: ``"sim_images"`` -> ``<package>/configs/sim_images.yaml``.

    Does not check that it exists (the loader names the missing file)."""
    return CONFIG_DIR / f"{name}.yaml"
