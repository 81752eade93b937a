"""The small models the project trains and ships, and ``hvla export`` that makes them.

Shipped models live in ``hvla_jax/assets/models/<name>/`` as exported model directories
(:func:`hvla_jax.checkpoint.save_export`: parameters without optimiser state, plus the config
and vocabulary files), so a fresh install runs ``hvla run`` with no training. Every loader
(``load_tokenizer``, ``load_lm``, ``load_vision_lm``, ``control.ppo.load_policy``) accepts an
exported directory as it accepts a training work directory.

    hvla export --workdir runs/lm --out hvla_jax/assets/models/lm
    hvla export --workdir runs/vision --lm hvla_jax/assets/models/lm --out hvla_jax/assets/models/vision
"""

from __future__ import annotations

import os

from hvla_jax.errors import CheckpointError

ASSETS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "assets", "models")
NAMES = ("tokenizer", "lm", "vision", "controller")


def path(name: str) -> str:
    """The shipped model directory ``name`` (one of NAMES); CheckpointError if not shipped."""
    if name not in NAMES:
        raise ValueError(f"shipped model: expected one of {NAMES}, got {name!r}")
    d = os.path.join(ASSETS_DIR, name)
    if not os.path.exists(os.path.join(d, "export.json")):
        raise CheckpointError(f"no shipped {name} model (pass a work directory)", path=d)
    return d


def available(name: str) -> bool:
    return os.path.exists(os.path.join(ASSETS_DIR, name, "export.json"))


def model_kind(workdir: str) -> str:
    """'tokenizer', 'lm', 'vision' or 'policy': what a work or exported directory holds."""
    from hvla_jax import checkpoint as ck

    meta = ck.read_export(workdir)
    if meta is not None:
        return meta["kind"]
    if os.path.exists(os.path.join(workdir, "observation_layout.json")):
        return "policy"
    cfg = ck.load_config_json(workdir)
    if cfg.get("vision_train", {}).get("lm"):
        return "vision"
    if os.path.exists(os.path.join(workdir, "vocab.json")):
        return "lm"
    if os.path.exists(os.path.join(workdir, "stats.npz")):
        return "tokenizer"
    raise CheckpointError(
        "cannot tell what this work directory holds (no observation_layout.json, vocab.json "
        "or stats.npz)",
        path=workdir,
    )


def export_model(workdir: str, out_dir: str, *, lm: str | None = None, step: int | None = None):
    """Export the model of ``workdir`` (its kind detected) to ``out_dir``; returns the kind.
    lm: for a vision adapter, the (exported) language model directory it points to."""
    kind = model_kind(workdir)
    if kind == "tokenizer":
        from hvla_jax.tokenizer.runner import export_tokenizer

        export_tokenizer(workdir, out_dir, step=step)
    elif kind == "lm":
        from hvla_jax.lm.runner import export_lm

        export_lm(workdir, out_dir, step=step)
    elif kind == "vision":
        if not lm:
            raise ValueError("--lm: a vision adapter's export needs the exported language model")
        from hvla_jax.vision.runner import export_vision

        export_vision(workdir, out_dir, lm, step=step)
    else:
        from hvla_jax.control.ppo import export_policy

        export_policy(workdir, out_dir, step=step)
    return kind


def export_cli(args) -> int:
    kind = export_model(args.workdir, args.out, lm=args.lm, step=args.step)
    size = sum(os.path.getsize(os.path.join(r, f)) for r, _, fs in os.walk(args.out) for f in fs)
    print(f"exported the {kind} of {args.workdir} to {args.out} ({size / 1e6:.1f} MB)")
    return 0


def add_export_parser(sub) -> None:
    e = sub.add_parser("export", help="a params-only copy of a trained model, for shipping")
    e.add_argument("--workdir", required=True, help="a training work directory")
    e.add_argument("--out", required=True, help="a new folder for the exported model")
    e.add_argument("--lm", help="for a vision adapter: the exported language model it uses")
    e.add_argument("--step", type=int, default=None, help="checkpoint step (default: latest)")
