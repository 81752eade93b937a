"""Orbax checkpoints with the config saved beside them.

A work directory holds ``config.json`` (the full config the run was started with) and
``checkpoints/<step>/`` (orbax, the state pytree plus extra JSON). Resuming with a different
config is refused with the fields that differ, so a checkpoint is never silently reinterpreted.
"""

from __future__ import annotations

import json
import os
from typing import Any

import jax
import orbax.checkpoint as ocp

from hvla_jax.errors import CheckpointError


def config_diff(
    a: dict[str, Any], b: dict[str, Any], prefix: str = "", defaults: dict | None = None
) -> list[str]:
    """Human-readable differences between two nested config dicts (a: the checkpoint's).

    defaults: the config's default values; a field the checkpoint predates (absent from a)
    whose value in b is its default is not a difference, so adding a config field does not
    orphan older checkpoints.
    """
    out = []
    for k in sorted(set(a) | set(b)):
        name = f"{prefix}{k}"
        sub = defaults.get(k) if isinstance(defaults, dict) else None
        if k not in a and k in b and isinstance(defaults, dict) and k in defaults:
            if b[k] == defaults[k]:
                continue
        if k not in a or k not in b:
            out.append(f"{name} (only in {'the checkpoint' if k in a else 'this run'})")
        elif isinstance(a[k], dict) and isinstance(b[k], dict):
            out += config_diff(a[k], b[k], name + ".", sub)
        elif a[k] != b[k]:
            out.append(f"{name}: checkpoint {a[k]!r}, this run {b[k]!r}")
    return out


def get_path(d: dict[str, Any], dotted: str):
    for key in dotted.split("."):
        if not isinstance(d, dict) or key not in d:
            return None
        d = d[key]
    return d


class Checkpointer:
    """Save and restore one training state pytree under ``workdir``.

    must_match: dotted config paths (sections or fields) that must be equal to resume;
      the rest (e.g. the number of steps, the logging period) may change between runs.
    """

    def __init__(
        self,
        workdir: str,
        config: dict[str, Any],
        *,
        must_match: tuple[str, ...],
        max_to_keep: int = 3,
        defaults: dict[str, Any] | None = None,
    ):
        self.workdir = os.path.abspath(workdir)
        # compared as JSON sees them (tuples are lists once saved)
        self.config = json.loads(json.dumps(config))
        self.must_match = must_match
        self.defaults = json.loads(json.dumps(defaults)) if defaults is not None else None
        os.makedirs(self.workdir, exist_ok=True)
        self._check_config()
        self.manager = ocp.CheckpointManager(
            os.path.join(self.workdir, "checkpoints"),
            options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
        )

    @property
    def config_path(self) -> str:
        return os.path.join(self.workdir, "config.json")

    def _check_config(self) -> None:
        if not os.path.exists(self.config_path):
            with open(self.config_path, "w") as f:
                json.dump(self.config, f, indent=2, sort_keys=True)
            return
        saved = load_config_json(self.workdir)
        diffs = config_diff(
            {k: get_path(saved, k) for k in self.must_match},
            {k: get_path(self.config, k) for k in self.must_match},
            defaults=(
                {k: get_path(self.defaults, k) for k in self.must_match} if self.defaults else None
            ),
        )
        if diffs:
            raise CheckpointError(
                "was made with another config; differs in " + "; ".join(diffs)
                + " (use a new --workdir, or the same config)",
                path=self.config_path,
            )  # fmt: skip
        # the fields allowed to change (e.g. a longer schedule) are refreshed
        with open(self.config_path, "w") as f:
            json.dump(self.config, f, indent=2, sort_keys=True)

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def save(self, step: int, state, extra: dict[str, Any] | None = None) -> None:
        self.manager.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(state),
                extra=ocp.args.JsonSave(extra or {}),
            ),
        )

    def restore(self, abstract_state, step: int | None = None):
        """(state, extra) of ``step`` (default: the latest). abstract_state: a like-shaped pytree;
        leaves without a sharding restore onto the default device, whatever devices saved them
        (a run saved on 4 GPUs loads on 1)."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise CheckpointError("no checkpoint to restore", path=self.workdir)
        default = jax.sharding.SingleDeviceSharding(jax.devices()[0])

        def struct(x):
            sds = ocp.utils.to_shape_dtype_struct(x)
            if getattr(sds, "sharding", None) is None:
                sds = jax.ShapeDtypeStruct(sds.shape, sds.dtype, sharding=default)
            return sds

        target = jax.tree_util.tree_map(struct, abstract_state)
        try:
            out = self.manager.restore(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(target), extra=ocp.args.JsonRestore()
                ),
            )
        except (ValueError, KeyError, TypeError) as e:  # a tree of other names or shapes
            raise CheckpointError(
                f"checkpoint {step} does not fit this code's state (another model version or "
                f"config?): {str(e).splitlines()[0][:300]}",
                path=self.workdir,
            ) from None
        return out["state"], out["extra"]

    def wait(self) -> None:
        self.manager.wait_until_finished()

    def close(self) -> None:
        self.manager.wait_until_finished()
        self.manager.close()


def load_config_json(workdir: str) -> dict[str, Any]:
    path = os.path.join(workdir, "config.json")
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        raise CheckpointError(
            "no config.json: not a training work directory", path=workdir
        ) from None
    except json.JSONDecodeError as e:
        raise CheckpointError(f"not valid JSON: {e}", path=path) from None
