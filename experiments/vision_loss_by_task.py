"""Held-out answer loss per task: a vision adapter against its language model alone.

With every cross-attention gate shut (tanh(alpha) = 0: the attention and its feed-forward add
nothing) an adapter is exactly the frozen language model it was trained on, so the two rows
this prints are the adapter and that model, on the same held-out rows (each scene's own
image for the adapter). Read beside ``hvla eval vision``'s ``vision`` and ``language_model``
success columns: a lower loss with fewer successes says the likelihood of the scripted
answers and the task criteria disagree. ``--bins`` also splits each loss by where in the
answer the token is (in token steps of ``num_parts`` tokens from the answer's start): is the
gain in the first steps, where the motion's kind is decided, or in its continuation?

    python experiments/vision_loss_by_task.py --workdir runs/vision_keep --data data/vision \
        --tokenizer hvla_jax/assets/models/tokenizer \
        --out experiments/results/vision_keep/loss_by_task.json

Prints a table (nats per answer token, overall and per task) and writes JSON. CPU or GPU.
"""

from __future__ import annotations

import argparse
import json
import os

import jax
import numpy as np

from hvla_jax.tokenizer.runner import load_tokenizer
from hvla_jax.vision import runner as vr

GATES = ("attn_gate", "mlp_gate")


def shut_gates(params):
    """The same parameters with every cross-attention gate at 0 (the language model alone)."""

    def shut(path, x):
        return x * 0 if str(getattr(path[-1], "key", path[-1])) in GATES else x

    return jax.tree_util.tree_map_with_path(shut, params)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workdir", required=True, help="a vision adapter (work dir or export)")
    ap.add_argument("--data", required=True, help="vision data root with test/")
    ap.add_argument("--tokenizer", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--batch-size", type=int, default=25)
    ap.add_argument(
        "--bins",
        default="0,2,6,14",
        help="first token step of each answer bin (comma list, ascending)",
    )
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)

    vlm = vr.load_vision_lm(args.workdir)
    tok = load_tokenizer(args.tokenizer)
    ds = vr.open_split(args.data, args.split, vlm.vcfg.image_size)
    rows = vr.prepare_data(vlm, tok, ds, 0)
    tasks = np.array([ds[i]["task"] for i in range(len(ds))])
    names = sorted(set(tasks.tolist()))
    out = {"workdir": args.workdir, "split": args.split, "rows": len(tasks), "loss": {}}
    for name, params in [("adapter", vlm.params), ("language_model", shut_gates(vlm.params))]:
        res = {"all": vr._evaluate(params, vlm.cfg, vlm.vcfg, rows, args.batch_size)["loss"]}
        for t in names:
            sub = vr._take(rows, np.where(tasks == t)[0])
            res[t] = vr._evaluate(params, vlm.cfg, vlm.vcfg, sub, args.batch_size)["loss"]
        out["loss"][name] = res
    # by answer position: the loss mask kept only where the answer token's step is in the bin
    edges = [int(b) for b in args.bins.split(",")]
    if edges != sorted(set(edges)) or edges[0] != 0:
        ap.error(f"--bins: expected ascending distinct token steps from 0, got {args.bins!r}")
    mask = rows["loss_mask"].astype(np.int64)
    step = (np.cumsum(mask, axis=1) - 1) // vlm.vocab.num_parts
    labels = [f"steps {lo}-{hi - 1}" for lo, hi in zip(edges, edges[1:], strict=False)] + [
        f"steps {edges[-1]}+"
    ]
    out["loss_by_step"] = {}
    for name, params in [("adapter", vlm.params), ("language_model", shut_gates(vlm.params))]:
        res = {}
        for label, lo, hi in zip(labels, edges, [*edges[1:], 1 << 30], strict=True):
            sub = dict(rows, loss_mask=(mask * ((step >= lo) & (step < hi))).astype(np.int32))
            res[label] = vr._evaluate(params, vlm.cfg, vlm.vcfg, sub, args.batch_size)["loss"]
        out["loss_by_step"][name] = res
    cols = ["all", *names]
    print("| model | " + " | ".join(cols) + " |")
    print("| --- |" + " ---: |" * len(cols))
    for name, res in out["loss"].items():
        print(f"| {name} | " + " | ".join(f"{res[c]:.3f}" for c in cols) + " |")
    print()
    print("| model | " + " | ".join(labels) + " |")
    print("| --- |" + " ---: |" * len(labels))
    for name, res in out["loss_by_step"].items():
        print(f"| {name} | " + " | ".join(f"{res[c]:.3f}" for c in labels) + " |")
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)
        print("wrote", args.out)
    return out


if __name__ == "__main__":
    main()
