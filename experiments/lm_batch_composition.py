"""What a training batch holds, for each token data set: examples, tokens and answer tokens.

    python experiments/lm_batch_composition.py --tokens parts=data/tokens10k \\
        --tokens whole_body=runs/tokens10k_wb [--config experiments/lm_gpu_medium.py]
        [--stage 2] [--batches 100] [--out experiments/results/lm_batch_composition.json]

Builds the training run's own batches (``hvla_jax.lm.runner.training_batches``, as ``hvla lm
train`` does) for ``--batches`` steps of the stage asked for and counts, per batch: the packed
examples (segments), the tokens that are not padding, the answer tokens (those with loss), and
the examples per training clip the stage's steps add up to. Two layouts trained for the same
steps on the same clips see as many examples as their batches hold: a layout whose examples are
shorter trains on more caption-motion pairs at the same compute.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os

import numpy as np


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tokens", action="append", required=True,
                   help="NAME=DIR of an `hvla lm data` folder; repeat for each set")  # fmt: skip
    p.add_argument("--config", default="experiments/lm_gpu_medium.py")
    p.add_argument("--stage", type=int, choices=(1, 2), default=2)
    p.add_argument("--batches", type=int, default=100)
    p.add_argument("--out", default=None,
                   help="JSON path (default experiments/results/lm_batch_composition.json, "
                        "_stage1 before .json for --stage 1)")  # fmt: skip
    args = p.parse_args()
    if args.batches < 1:
        p.error(f"--batches {args.batches}: expected at least 1")
    if args.out is None:
        suffix = "_stage1" if args.stage == 1 else ""
        args.out = f"experiments/results/lm_batch_composition{suffix}.json"

    from data_pipelines.instructions import TokenDataset
    from hvla_jax import config as cfg_lib
    from hvla_jax.lm import runner

    t = cfg_lib.load_config_file(args.config).lm_train
    first, steps = (0, t.low_quality_steps) if args.stage == 1 else (
        t.low_quality_steps, t.high_quality_steps)  # fmt: skip
    rows = []
    for spec in args.tokens:
        name, sep, path = spec.partition("=")
        if not sep or not name:
            raise SystemExit(f"--tokens {spec!r}: expected NAME=DIR")
        if not os.path.isfile(os.path.join(path, "info.json")):
            raise SystemExit(f"--tokens {spec}: {path} has no info.json (an `hvla lm data` folder)")
        data = TokenDataset(path)
        vocab = runner._vocab(data.text, data)
        make = runner.training_batches(t, data, path, vocab, data.text)
        if make.stages[args.stage - 1] is None:
            raise SystemExit(f"--stage {args.stage}: {args.config} trains no clips of {path} "
                             "in that stage")  # fmt: skip
        stage_clips = len(make.stages[args.stage - 1][0])
        ex, tok, ans = [], [], []
        for s in range(first, first + args.batches):
            _, b = make(s)
            seg = b["segment_ids"]
            ex.append(int(sum(len(np.unique(r[r > 0])) for r in seg)))
            tok.append(int((seg > 0).sum()))
            ans.append(int(b["loss_mask"].sum()))
        e = float(np.mean(ex))
        rows.append({
            "name": name, "tokens": path, "num_parts": int(data.info["num_parts"]),
            "stage_clips": stage_clips, "examples_per_batch": e,
            "tokens_per_batch": float(np.mean(tok)), "answer_tokens_per_batch": float(np.mean(ans)),
            "tokens_per_example": float(np.sum(tok) / np.sum(ex)),
            "fill": float(np.mean(tok)) / (t.batch_size * t.seq_len),
            "examples_per_clip_over_stage": e * steps / max(stage_clips, 1),
        })  # fmt: skip
    print(f"\nstage {args.stage} ({steps} steps) of {args.config}: {t.batch_size} x {t.seq_len}, "
          f"{args.batches} batches each")  # fmt: skip
    print(f"{'set':<12} {'parts':>5} {'examples':>9} {'tokens':>8} {'answer':>8} "
          f"{'tok/example':>11} {'fill':>6} {'examples/clip':>14}")  # fmt: skip
    for r in rows:
        print(f"{r['name']:<12} {r['num_parts']:>5} {r['examples_per_batch']:>9.1f} "
              f"{r['tokens_per_batch']:>8.0f} {r['answer_tokens_per_batch']:>8.0f} "
              f"{r['tokens_per_example']:>11.1f} {r['fill']:>6.1%} "
              f"{r['examples_per_clip_over_stage']:>14.1f}")  # fmt: skip
    out = {"date": datetime.date.today().isoformat(), "config": args.config,
           "stage": args.stage, "steps": steps, "batches": args.batches, "rows": rows}  # fmt: skip
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
