"""Control on the G1: the MJX tracking environment and its reference clips.

Environments are registered here by name (a small read-only registry of our own: Playground's
``registry.load`` first calls ``ensure_menagerie_exists()``, which tries to ``git clone`` the
menagerie when it is absent, and nothing here may download)::

    from hvla_jax.control import envs
    env = envs.get("G1Tracking", references=refs)          # TrackingEnv
    cfg = envs.default_config("G1Tracking")
    randomizer = envs.domain_randomizer("G1Tracking")
"""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any

from ml_collections import config_dict

from hvla_jax.control import tracking_env


class _Registry:
    """Name -> (environment class, default config, domain randomiser); fixed at import."""

    def __init__(self, entries: dict[str, tuple[type, Callable, Callable | None]]):
        self._entries = types.MappingProxyType(dict(entries))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def _entry(self, name: str):
        if name not in self._entries:
            raise ValueError(
                f"unknown environment {name!r}; expected one of {', '.join(self.names)}"
            )
        return self._entries[name]

    def get(
        self,
        name: str,
        config: config_dict.ConfigDict | None = None,
        config_overrides: dict[str, Any] | None = None,
        **kwargs: Any,
    ):
        """Build environment ``name`` (kwargs go to its constructor, e.g. ``references``)."""
        cls, cfg_fn, _ = self._entry(name)
        return cls(config=config or cfg_fn(), config_overrides=config_overrides, **kwargs)

    def default_config(self, name: str) -> config_dict.ConfigDict:
        return self._entry(name)[1]()

    def domain_randomizer(self, name: str) -> Callable | None:
        return self._entry(name)[2]


envs = _Registry(
    {
        "G1Tracking": (
            tracking_env.TrackingEnv,
            tracking_env.default_config,
            tracking_env.domain_randomize,
        ),
    }
)

__all__ = ["envs"]
