"""How much can the answers gain from knowing where the object is? An upper bound for the
vision adapter, with the image encoder replaced by an oracle.

The adapter's cross-attention layers (the same :class:`~hvla_jax.vision.model.GatedCrossAttention`
over the same frozen language model, trained the same way) read "visual tokens" made from the
scene's recorded target position instead of its image: ``position_target`` (direction and
distance) -> Fourier features -> an MLP -> ``--tokens`` tokens of width ``vision.d_model``.
Held-out answer loss with each row's own position against another row's (``oracle_gain``,
nats per answer token) is then what perfect vision could buy this language model and
tokenizer; the image adapter's ``image_gain`` (``hvla vision eval``) can be read against it.

    python experiments/vision_oracle.py --data data/vision --lm runs/lm_cpu_small \
        --tokenizer runs/tok_cpu_small --steps 800 --out experiments/results/vision_oracle.json

Prints a table (overall and per task) and writes JSON. CPU or GPU.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from hvla_jax.config import VisionConfig, VisionTrainConfig
from hvla_jax.lm.runner import load_lm
from hvla_jax.lm.training import answer_loss
from hvla_jax.tokenizer.runner import load_tokenizer
from hvla_jax.vision import model as vm
from hvla_jax.vision import runner as vr
from hvla_jax.vision import training as vt


class Oracle(nn.Module):
    """position_target [B, 3] -> visual tokens [B, n, Dv]."""

    n: int
    width: int

    @nn.compact
    def __call__(self, pos):
        freqs = 2.0 ** jnp.arange(4.0)
        ang = pos[..., None] * freqs * jnp.pi  # [B, 3, 4]
        f = jnp.concatenate([pos, jnp.sin(ang).reshape(len(pos), -1),
                             jnp.cos(ang).reshape(len(pos), -1)], -1)  # fmt: skip
        h = nn.gelu(nn.Dense(4 * self.width)(f))
        h = nn.Dense(self.n * self.width)(h).reshape(len(pos), self.n, self.width)
        return nn.LayerNorm()(h)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default="data/vision")
    p.add_argument("--lm", default="runs/lm_cpu_small")
    p.add_argument("--tokenizer", default="runs/tok_cpu_small")
    p.add_argument("--steps", type=int, default=800)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--learning-rate", type=float, default=1e-3)
    p.add_argument("--gate-init", type=float, default=0.5)
    p.add_argument("--cross-heads", type=int, default=4)
    p.add_argument("--tokens", type=int, default=4, help="oracle visual tokens per example")
    p.add_argument("--width", type=int, default=128, help="visual token width (vision.d_model)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="experiments/results/vision_oracle.json")
    args = p.parse_args(argv)

    lm = load_lm(args.lm)
    tok = load_tokenizer(args.tokenizer)
    vcfg = VisionConfig(
        d_model=args.width, n_heads=4, gate_init=args.gate_init, cross_heads=args.cross_heads
    )
    tcfg = VisionTrainConfig(steps=args.steps, learning_rate=args.learning_rate,
                             batch_size=args.batch_size)  # fmt: skip
    split = {}
    for name in ("train", "test"):
        ds = vr.open_split(args.data, name, vcfg.image_size)
        rows = vr.prepare_data(lm, tok, ds)
        rows.pop("images")
        if "target_position" not in rows:
            raise ValueError(f"{args.data}/{name}: examples without scene target positions")
        split[name] = (rows, np.array([r["task"] for r in ds.rows]))
    length = max(split["train"][0]["tokens"].shape[1], split["test"][0]["tokens"].shape[1])
    train = vr.pad_rows(split["train"][0], length, lm.vocab.pad_id)
    test = vr.pad_rows(split["test"][0], length, lm.vocab.pad_id)
    tasks = split["test"][1]

    oracle = Oracle(args.tokens, args.width)
    rng = jax.random.PRNGKey(args.seed)
    vis = vm.init_vision_params(lm.cfg, vcfg, rng)
    params = {
        "lm": lm.params,
        "vision": {"xattn": vis["xattn"],
                   "oracle": oracle.init(rng, jnp.zeros((1, 3)))["params"]},
    }  # fmt: skip
    tx = vt.make_optimizer(tcfg)  # AdamW on the vision subtree, nothing on the frozen lm
    opt = tx.init(params)

    def loss(params, batch):
        visual = oracle.apply({"params": params["vision"]["oracle"]}, batch["target_position"])
        logits, _ = vm.apply(params, lm.cfg, vcfg, batch["tokens"], visual, batch["positions"],
                             batch["segment_ids"])  # fmt: skip
        return answer_loss(logits, batch)

    @jax.jit
    def step(params, opt, batch):
        (l, m), g = jax.value_and_grad(loss, has_aux=True)(params, batch)
        up, opt = tx.update(g, opt, params)
        params = dict(params, vision=optax.apply_updates(params["vision"], up["vision"]))
        return params, opt, l

    eval_fn = jax.jit(lambda params, b: loss(params, b)[1])

    def evaluate(params, rows, mask):
        tot, w = 0.0, 0.0
        idx_all = np.flatnonzero(mask)
        for lo in range(0, len(idx_all), 32):
            idx = idx_all[lo : lo + 32]
            pad = np.concatenate([idx, np.full(32 - len(idx), idx[-1])])
            b = {k: jnp.asarray(v[pad]) for k, v in rows.items()}
            keep = (np.arange(32) < len(idx)).astype(np.int32)
            b["loss_mask"] = b["loss_mask"] * jnp.asarray(keep)[:, None]
            m = jax.device_get(eval_fn(params, b))
            tot += float(m["loss"]) * float(m["answer_tokens"])
            w += float(m["answer_tokens"])
        return tot / max(w, 1.0)

    t0 = time.perf_counter()
    for s in tqdm(range(args.steps), desc="oracle", unit="step"):
        b = vr.make_batch(train, s, args.batch_size, args.seed, 0.0)
        params, opt, l = step(params, opt, {k: jnp.asarray(v) for k, v in b.items()})
        if (s + 1) % 100 == 0:
            tqdm.write(f"step {s + 1}: loss {float(l):.4f}")
    train_s = time.perf_counter() - t0
    # another row's position: rolled within each task, so only where-the-object-is changes
    other = dict(test)
    tp = test["target_position"].copy()
    for t in np.unique(tasks):
        i = np.flatnonzero(tasks == t)
        tp[i] = np.roll(tp[i], 1, axis=0)
    other["target_position"] = tp
    rows_out = {}
    for t in [None, *sorted(np.unique(tasks))]:
        mask = np.ones(len(tasks), bool) if t is None else tasks == t
        own, oth = evaluate(params, test, mask), evaluate(params, other, mask)
        rows_out[t or "all"] = {"loss": own, "loss_other_position": oth, "oracle_gain": oth - own,
                                "examples": int(mask.sum())}  # fmt: skip
    gates = jax.device_get(params["vision"]["xattn"]["attn_gate"])
    print(f"\n{'task':<10} {'n':>4} {'loss':>8} {'other pos':>10} {'oracle gain':>12}")
    for t, r in rows_out.items():
        print(f"{t:<10} {r['examples']:>4} {r['loss']:>8.4f} {r['loss_other_position']:>10.4f} "
              f"{r['oracle_gain']:>12.4f}")  # fmt: skip
    print("cross-attention gates tanh(alpha):", np.round(np.tanh(gates), 3).tolist())
    out = {"args": vars(args), "device": jax.devices()[0].device_kind, "train_seconds": train_s,
           "attn_gates": np.tanh(gates).tolist(), "results": rows_out}  # fmt: skip
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
