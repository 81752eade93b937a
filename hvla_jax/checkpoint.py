"""Orbax checkpoints with the config saved beside them.

A work directory holds ``config.json`` (the full config the run was started with) and
``checkpoints/<step>/`` (orbax, the state pytree plus extra JSON). Resuming with a different
config is refused with the fields that differ, so a checkpoint is never silently reinterpreted.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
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
            if not isinstance(b[k], dict):  # say what the older run ran with: --set it
                out.append(f"{name}: checkpoint {defaults[k]!r} (made before the field "
                           f"existed), this run {b[k]!r}")  # fmt: skip
                continue
        if k not in a or k not in b:
            out.append(f"{name} (only in {'the checkpoint' if k in a else 'this run'})")
        elif isinstance(a[k], dict) and isinstance(b[k], dict):
            out += config_diff(a[k], b[k], name + ".", sub)
        elif a[k] != b[k] and not _same_path(a[k], b[k]):
            out.append(f"{name}: checkpoint {a[k]!r}, this run {b[k]!r}")
    return out


def without_paths(d: dict[str, Any], paths: tuple[str, ...]) -> dict[str, Any]:
    """A copy of ``d`` (keys: dotted section paths, e.g. ``"tokenizer"`` or ``"lm_train.seed"``)
    without the fields ``paths`` name inside its sections (``"tokenizer.stream_impl"``)."""
    out = json.loads(json.dumps(d))
    for path in paths:
        for key, value in out.items():
            if path.startswith(key + ".") and isinstance(value, dict):
                *parents, leaf = path[len(key) + 1 :].split(".")
                for p in parents:
                    value = value.get(p, {}) if isinstance(value, dict) else {}
                if isinstance(value, dict):
                    value.pop(leaf, None)
    return out


def _same_path(a: Any, b: Any) -> bool:
    """Two strings that name one path as written (``./data/x/`` and ``data/x``, ``~/d`` and
    the home folder's ``d``). Relative paths stay relative: the folder a run starts from is
    not known here. Strings that are not paths are unchanged by this and compare as before."""
    if not (isinstance(a, str) and isinstance(b, str) and a and b):
        return False
    norm = lambda p: os.path.normpath(os.path.expanduser(p))  # noqa: E731
    return norm(a) == norm(b)


_MISSING = object()


def has_path(d: dict[str, Any], dotted: str) -> bool:
    return get_path(d, dotted, _MISSING) is not _MISSING


def get_path(d: dict[str, Any], dotted: str, missing=None):
    for key in dotted.split("."):
        if not isinstance(d, dict) or key not in d:
            return missing
        d = d[key]
    return d


class Checkpointer:
    """Save and restore one training state pytree under ``workdir``.

    must_match: dotted config paths (sections or fields) that must be equal to resume;
      the rest (e.g. the number of steps, the logging period) may change between runs.
    may_differ: dotted paths inside a ``must_match`` section that may change all the same
      (e.g. ``tokenizer.stream_impl``: how the same network runs, not what it is).
    read_only: only restore (loading a trained model): nothing under ``workdir`` is written,
      so a model in a read-only folder (an installed package, a shared disk) loads.
    """

    def __init__(
        self,
        workdir: str,
        config: dict[str, Any],
        *,
        must_match: tuple[str, ...],
        max_to_keep: int = 3,
        defaults: dict[str, Any] | None = None,
        read_only: bool = False,
        may_differ: tuple[str, ...] = (),
    ):
        self.workdir = os.path.abspath(workdir)
        # compared as JSON sees them (tuples are lists once saved)
        self.config = json.loads(json.dumps(config))
        self.must_match = must_match
        self.may_differ = may_differ
        self.defaults = json.loads(json.dumps(defaults)) if defaults is not None else None
        self.read_only = read_only
        if not read_only:
            os.makedirs(self.workdir, exist_ok=True)
            self._check_config()
        elif not os.path.isdir(os.path.join(self.workdir, "checkpoints")):
            raise CheckpointError("holds no checkpoint (no checkpoints/ folder)", path=self.workdir)
        absl = logging.getLogger("absl")
        level = absl.level
        if read_only:  # orbax warns that the folder is read only, which is what was asked
            absl.setLevel(logging.ERROR)
        try:
            self.manager = ocp.CheckpointManager(
                os.path.join(self.workdir, "checkpoints"),
                options=ocp.CheckpointManagerOptions(
                    max_to_keep=None if read_only else max_to_keep,
                    save_interval_steps=0 if read_only else 1,
                    create=not read_only,
                    read_only=read_only,
                ),
            )
        finally:
            absl.setLevel(level)

    @property
    def config_path(self) -> str:
        return os.path.join(self.workdir, "config.json")

    def _write_config(self) -> None:
        # process 0's file (several processes share one work directory), replaced whole so
        # that another process never reads half of it
        if jax.process_index() != 0:
            return
        tmp = f"{self.config_path}.tmp{os.getpid()}"
        with open(tmp, "w") as f:
            json.dump(self.config, f, indent=2, sort_keys=True)
        os.replace(tmp, self.config_path)

    def _check_config(self) -> None:
        if not os.path.exists(self.config_path):
            self._write_config()
            return
        saved = load_config_json(self.workdir)

        def compared(config):  # a field the checkpoint predates is absent, so defaults apply
            out = {k: get_path(config, k) for k in self.must_match if has_path(config, k)}
            return without_paths(out, self.may_differ)

        diffs = config_diff(
            compared(saved),
            compared(self.config),
            defaults=compared(self.defaults) if self.defaults else None,
        )
        if diffs:
            raise CheckpointError(
                "was made with another config; differs in " + "; ".join(diffs)
                + " (use a new --workdir, or the same config)",
                path=self.config_path,
            )  # fmt: skip
        # the fields allowed to change (e.g. a longer schedule) are refreshed
        self._write_config()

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


# --------------------------------------------------------------------------------------------
# Exported models: what inference needs (parameters, no optimiser state), for shipping.

EXPORT_FILE = "export.json"
EXPORT_VERSION = 1


def save_export(out_dir: str, tree, meta: dict[str, Any]) -> None:
    """Write ``tree`` (parameters) under ``out_dir/params`` (orbax) and ``meta`` (its ``kind``
    and whatever a loader needs beside the config files) as ``out_dir/export.json``."""
    out_dir = os.path.abspath(out_dir)
    path = os.path.join(out_dir, "params")
    if os.path.exists(path):
        raise CheckpointError("already holds exported parameters (use a new --out)", path=path)
    os.makedirs(out_dir, exist_ok=True)
    ckptr = ocp.StandardCheckpointer()
    ckptr.save(path, jax.device_get(tree))
    ckptr.wait_until_finished()
    ckptr.close()
    with open(os.path.join(out_dir, EXPORT_FILE), "w") as f:
        json.dump({"version": EXPORT_VERSION, **meta}, f, indent=2, sort_keys=True)


def read_export(model_dir: str) -> dict[str, Any] | None:
    """The export metadata of ``model_dir``, or None when it is a training work directory."""
    path = os.path.join(model_dir, EXPORT_FILE)
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            meta = json.load(f)
    except json.JSONDecodeError as e:
        raise CheckpointError(f"not valid JSON: {e}", path=path) from None
    if meta.get("version") != EXPORT_VERSION or "kind" not in meta:
        raise CheckpointError(
            f"expected an export of version {EXPORT_VERSION} with a 'kind', got "
            f"version {meta.get('version')!r}, kind {meta.get('kind')!r}",
            path=path,
        )
    return meta


def write_export(src_dir: str, out_dir: str, tree, *, kind: str, files: tuple[str, ...],
                 step: int | None = None, **meta: Any) -> str:  # fmt: skip
    """Export ``tree`` (the parameters inference needs) of the model trained in ``src_dir``:
    :func:`save_export` with its kind, source and step (default: the latest under
    ``src_dir``), and a copy of the named side files (config, vocabulary, statistics...)."""
    save_export(out_dir, tree, {"kind": kind, "source": src_dir,
                                "step": source_step(src_dir, step), **meta})  # fmt: skip
    copy_model_files(src_dir, out_dir, files)
    return out_dir


def restore_export(model_dir: str, abstract_tree, kind: str, step: int | None = None):
    """The exported parameters of ``model_dir`` restored into ``abstract_tree``'s shapes;
    CheckpointError when the export is of another kind, of another ``step`` than one asked
    for (an export holds one step), or does not fit."""
    meta = read_export(model_dir)
    if meta is None:
        raise CheckpointError("not an exported model (no export.json)", path=model_dir)
    if meta["kind"] != kind:
        raise CheckpointError(f"is an exported {meta['kind']}, expected a {kind}", path=model_dir)
    if step is not None and meta.get("step") != step:
        raise CheckpointError(
            f"is an export of step {meta.get('step')}; step {step} was asked for", path=model_dir
        )
    default = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    target = jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=default), abstract_tree
    )
    ckptr = ocp.StandardCheckpointer()
    try:
        return ckptr.restore(os.path.join(os.path.abspath(model_dir), "params"), target)
    except (ValueError, KeyError, TypeError, FileNotFoundError) as e:
        raise CheckpointError(
            f"exported parameters do not fit this code's model (another config or version?): "
            f"{str(e).splitlines()[0][:300]}",
            path=os.path.join(model_dir, "params"),
        ) from None
    finally:
        ckptr.close()


def copy_model_files(src_dir: str, out_dir: str, names: tuple[str, ...]) -> None:
    """Copy the named files of a work directory that exist (config, vocabulary, statistics...)."""
    os.makedirs(out_dir, exist_ok=True)
    for name in names:
        src = os.path.join(src_dir, name)
        if os.path.exists(src):
            shutil.copy(src, os.path.join(out_dir, name))


def source_step(workdir: str, step: int | None = None) -> int | None:
    """The checkpoint step a model is loaded from: ``step``, an export's recorded step, or the
    latest under ``workdir/checkpoints``."""
    if step is not None:
        return int(step)
    meta = read_export(workdir)
    if meta is not None:
        return meta.get("step")
    ckpt_dir = os.path.join(workdir, "checkpoints")
    steps = [int(n) for n in os.listdir(ckpt_dir) if n.isdigit()] if os.path.isdir(ckpt_dir) else []
    return max(steps) if steps else None


def params_fingerprint(tree) -> str:
    """A hash of a parameter pytree's names, shapes, dtypes and values (sha1, hex)."""
    import hashlib

    import numpy as np

    h = hashlib.sha1()
    for path, leaf in jax.tree_util.tree_flatten_with_path(jax.device_get(tree))[0]:
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(f"{jax.tree_util.keystr(path)}:{a.shape}:{a.dtype}".encode())
        h.update(a.tobytes())
    return h.hexdigest()
