"""Prompt-swap gains (hvla_jax.lm.probe) at every kept checkpoint of a language-model run:
when, in training, does the model start to read each condition?

    python experiments/lm_gains_over_training.py --workdir runs/lm_long --tokens data/tokens10k \
        --out experiments/results/lm_gains_long

Prints a table (step × subtask: gain in nats per answer token, and the held-out answer loss)
and writes ``gains.json`` and ``gains.png`` under --out.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workdir", required=True, help="an `hvla lm train` work directory")
    ap.add_argument("--tokens", required=True, help="its token dataset (held-out split used)")
    ap.add_argument("--subtasks", default="caption_to_motion/plain,occlusion_to_motion/arms,"
                    "state_to_motion/first,time_to_motion/frames")  # fmt: skip
    ap.add_argument("--clips", type=int, default=128)
    ap.add_argument("--split", default="test")
    ap.add_argument("--seq-len", type=int, default=384)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    from data_pipelines.instructions import TokenDataset
    from hvla_jax.lm import probe
    from hvla_jax.lm.runner import load_lm
    from hvla_jax.lm_commands import gain_subtasks

    try:
        names = gain_subtasks(args.subtasks, "--subtasks")
    except ValueError as e:
        raise SystemExit(str(e)) from None
    if not names:
        raise SystemExit("--subtasks: name at least one subtask")
    data = TokenDataset(args.tokens)
    idx = [i for i in data.indices(args.split) if data.index[i]["captions"]][: args.clips]
    if len(idx) < 2:
        raise SystemExit(f"--tokens {args.tokens}: fewer than 2 captioned {args.split} clips")
    clips = [data.clip(i) for i in idx]
    cdir = os.path.join(args.workdir, "checkpoints")
    steps = sorted(int(n) for n in os.listdir(cdir) if n.isdigit()) if os.path.isdir(cdir) else []
    if not steps:
        raise SystemExit(f"--workdir {args.workdir}: no checkpoints")
    rows = []
    print(f"{'step':>6} " + " ".join(f"{n.split('/')[0][:18]:>18}" for n in names) + "   loss")
    for step in steps:
        lm = load_lm(args.workdir, step=step)
        g = probe.prompt_gains(lm, clips, names, seq_len=args.seq_len)
        rows.append({"step": step, "gains": g})
        loss = np.mean([v["loss"] for v in g.values()])
        print(f"{step:>6} " + " ".join(
            f"{g[n]['gain']:>+11.4f}±{(g[n]['gain_hi'] - g[n]['gain']):.4f}" if n in g
            else f"{'-':>18}" for n in names) + f"  {loss:.3f}", flush=True)  # fmt: skip
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "gains.json"), "w") as f:
        json.dump({"workdir": args.workdir, "tokens": args.tokens, "clips": len(clips),
                   "split": args.split, "rows": rows}, f, indent=2)  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for n in names:
        pts = [(r["step"], r["gains"][n]) for r in rows if n in r["gains"]]
        if pts:
            s = [p[0] for p in pts]
            ax.errorbar(s, [p[1]["gain"] for p in pts],
                        yerr=[p[1]["gain_hi"] - p[1]["gain"] for p in pts], label=n, capsize=3,
                        marker="o")  # fmt: skip
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("training step")
    ax.set_ylabel("prompt-swap gain (nats / answer token)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "gains.png"), dpi=120)
    print(f"wrote {args.out}/gains.json and gains.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
