"""The seed's text-to-motion tables, regenerated: models generate for held-out clips, the frozen
evaluator embeds, :mod:`hvla_jax.eval.t2m` scores with repeated draws.

A *model* is a (language-motion model, motion tokenizer) pair; the compositional model and the
whole-body-VQ baseline are two of them. A *tier* is a set of conditions of the seed's
controllable-generation table, each built from the held-out clip itself:

====== ======================================  ==================================
tier   prompt (subtask)                         conditional metric
====== ======================================  ==================================
D      caption_to_motion                        -
T      time_to_motion/frames                    duration error (frames)
A      occlusion_to_motion/<a random part>      completion MPJPE of that part (mm)
S_n    state_to_motion/at_n                     state error at frame n (mm, pose)
D+T    caption_time_to_motion/frames            duration error
D+A    occlusion_caption_to_motion/<part>       completion MPJPE
D+S_n  caption_state_to_motion/at_n             state error at frame n
D+S1SN caption_state_to_motion/first_last       state error at the first/last frames
====== ======================================  ==================================

The generated motion of a tier is compared with the real held-out motions (FID, Diversity)
and, with its caption, in the evaluator's space (R-precision, MM-Dist). State errors compare
root-relative poses (where the body is depends on the generated trajectory). Occlusion needs
part tokens, so the whole-body baseline skips the A tiers.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import numpy as np

from hvla_jax import skeleton, tasks
from hvla_jax.eval import t2m
from hvla_jax.lm.generation import answer_to_motion, generate_answers

# the seed's tiers, then the root <Track> ones (issue 5's trajectory error): Tr, D+Tr
TIERS = ("D", "T", "A", "S_n", "D+T", "D+A", "D+S_n", "D+S1SN", "Tr", "D+Tr")
MAX_STEPS = 50  # 10 s at 4 frames a token and 20 fps
SINGLE_PARTS = tuple(n for n, idx in tasks.OCCLUSIONS if len(idx) == 1)
TIME_LENGTHS = ("free", "forced")


@dataclasses.dataclass
class HeldOut:
    """Held-out clips as the tables use them: canonical joints, one caption each, tokens of
    the model's tokenizer."""

    joints: list[np.ndarray]
    captions: list[str]
    fps: float


def _prompt(tier: str, caption: str, tokens: np.ndarray, frames: int, fpt: int, rng,
            time_length: str = "free", joints: np.ndarray | None = None):  # fmt: skip
    """(segments, min_steps, max_steps, condition) for one clip (``joints``: its canonical
    joints, which the <Track> tiers Tr and D+Tr take the root's trajectory from; the answer
    then has the clip's token steps, one per track point).

    time_length: for the <Time> tiers (T, D+T), "free" leaves the answer's length to the model,
    so that the duration error measures whether it obeys the condition; "forced" holds it to the
    asked duration in whole tokens, as ``hvla generate --time`` decodes, so that the duration
    error is only the rounding to a token and FID is that of the deployed decoding."""
    if time_length not in TIME_LENGTHS:
        raise ValueError(f"time_length: expected one of {TIME_LENGTHS}, got {time_length!r}")
    steps = tokens.shape[0]
    cond: dict = {}
    spans = {"<Caption>": tasks.caption_span(caption)}
    if "T" in tier.split("+") or tier == "T":
        spans["<Time>"] = tasks.time_span(frames, "frames")
        lo, hi = (steps, steps) if time_length == "forced" else (1, MAX_STEPS)
        cond["frames"] = frames
    else:
        lo, hi = 1, MAX_STEPS
    if tier.endswith("A"):
        part = SINGLE_PARTS[int(rng.integers(len(SINGLE_PARTS)))]
        spans["<Occlusion>"] = tasks.occlusion_span(tokens, dict(tasks.OCCLUSIONS)[part])
        lo = hi = steps
        cond["part"] = part
    if tier.endswith("S_n"):
        n = int(rng.integers(steps))
        spans["<State>"] = tasks.state_span(tokens[n])
        spans["<Time>"] = tasks.time_span(n * fpt, "frames")
        lo = max(lo, n + 1)
        hi = max(hi, lo)
        cond["state_frames"] = [n * fpt]
    if tier.endswith("Tr"):
        if joints is None:
            raise ValueError(f"tier {tier}: needs the clip's joints (its root trajectory)")
        track = tasks.compute_tracks(joints, fpt)[0]
        spans["<Track>"] = tasks.track_span(track, 0)
        lo = hi = steps
        cond["track"], cond["frames_per_token"] = track, fpt
    if tier.endswith("S1SN"):
        spans["<State1>"] = tasks.state_span(tokens[0])
        spans["<StateN>"] = tasks.state_span(tokens[-1])
        cond["state_frames"] = [0, -1]
    name = {
        "D": "caption_to_motion/plain",
        "T": "time_to_motion/frames",
        "A": "occlusion_to_motion/{p}",
        "S_n": "state_to_motion/at_n",
        "D+T": "caption_time_to_motion/frames",
        "D+A": "occlusion_caption_to_motion/{p}",
        "D+S_n": "caption_state_to_motion/at_n",
        "D+S1SN": "caption_state_to_motion/first_last",
        "Tr": "track_to_motion/root",
        "D+Tr": "track_caption_to_motion/root",
    }[tier].format(p=cond.get("part", "").replace(" ", "_"))
    template = tasks.get_subtask(name).templates[0]
    return tuple(tasks.fill_template(template, spans)), lo, hi, cond


def generate_for_tier(
    lm, tok, held: HeldOut, clip_tokens: Sequence[np.ndarray], tier: str, seed: int, *,
    batch: int = 64, temperature: float = 1.0, guidance: float = 1.0, guidance_steps: int = 0,
    time_length: str = "free",
) -> tuple[list[np.ndarray], list[dict]]:  # fmt: skip
    """One generated clip (joints [T, 15, 3]) per held-out clip for ``tier`` (``guidance``: the
    caption-guidance weight of :func:`~hvla_jax.lm.generation.generate_answers`, 1 = off;
    ``guidance_steps``: on the first this many token steps only, 0 = all; ``time_length``: as
    :func:`_prompt`)."""
    from hvla_jax.tokenizer import api

    rng = np.random.default_rng([seed, TIERS.index(tier)])
    fpt = tok.frames_per_token
    items = [
        _prompt(tier, c, t, len(j), fpt, rng, time_length, joints=j)
        for c, t, j in zip(held.captions, clip_tokens, held.joints, strict=True)
    ]
    out: list[np.ndarray | None] = [None] * len(items)
    cap = max(it[2] for it in items)
    key = jax.random.PRNGKey(seed)
    # per-row length bounds are traced (one compilation for every chunk of this size)
    for s in range(0, len(items), batch):
        chunk = list(range(s, min(s + batch, len(items))))
        key, sub = jax.random.split(key)
        answers = generate_answers(
            lm, [items[i][0] for i in chunk], sub, kind="motion", max_steps=cap,
            row_min_steps=[items[i][1] for i in chunk], row_max_steps=[items[i][2] for i in chunk],
            temperature=temperature, guidance=guidance, guidance_steps=guidance_steps,
        )  # fmt: skip
        for i, a in zip(chunk, answers, strict=True):
            out[i] = api.decode(tok, answer_to_motion(lm, a))
    return out, [it[3] for it in items]


def conditional_metric(tier: str, gen: list[np.ndarray], conds: list[dict], held: HeldOut) -> dict:
    """The tier's condition error (mean over clips) in mm or frames."""
    if tier in ("T", "D+T"):
        err = t2m.duration_error(gen, [c["frames"] for c in conds], held.fps)
        # generated lengths come in whole tokens: even an exact answer to 37 frames is 36 or 40
        return {"duration_error_frames": float(err.frames.mean())}
    if tier.endswith("Tr"):
        # the generated root's trajectory (canonical frame, at the token rate) against the
        # real one the prompt gave (quantised there to the track bins)
        err = t2m.trajectory_error(gen, [c["track"] for c in conds], "root",
                                   frames_per_token=conds[0]["frames_per_token"])  # fmt: skip
        return {"trajectory_error_mm": float(err.mean())}
    if tier.endswith("A"):
        # limbs relative to the root; the torso, whose tokens carry the root trajectory (and
        # whose joints include the pelvis, 0 by construction root-relative), in global
        # coordinates: completing it means completing where the body goes
        errs = []
        for g, c, real in zip(gen, conds, held.joints, strict=True):
            n = min(len(g), len(real))
            rel = c["part"] != "torso"
            errs.append(t2m.completion_mpjpe([g[:n]], [real[:n]], c["part"], root_relative=rel)[0])
        return {"completion_mpjpe_mm": float(np.mean(errs))}
    if "S" in tier:
        poses, frames, ok = [], [], []
        for g, c, real in zip(gen, conds, held.joints, strict=True):
            f = [x if x >= 0 else len(real) + x for x in c["state_frames"]]
            gf = [x if x < len(g) else len(g) - 1 for x in f]
            if c["state_frames"] == [0, -1]:
                gf = [0, len(g) - 1]
            poses.append(real[f])
            frames.append(gf)
            ok.append(g)
        # the <State> codes hold a pose in its own heading frame, not where the body faces
        err = t2m.state_error(ok, poses, frames, heading_aligned=True)
        return {"state_error_mm": float(err.mean())}
    return {}


def run_tables(
    models: dict[str, tuple], evaluator, held: HeldOut, *, tiers: Sequence[str] = ("D",),
    repeats: int = 20, batch: int = 64, temperature: float = 1.0, guidance: float = 1.0,
    guidance_steps: int = 0, time_length: str = "free", mm_captions: int = 32,
    mm_generations: int = 10, progress=print,
) -> dict:  # fmt: skip
    """{model: {tier: {metric: Estimate-dict}}} plus the real-data reference row ("real") and,
    under "reconstructed", the real clips after each model's tokenizer round trip
    ({model: {"D": ...}}, one per distinct tokenizer): what the model's best possible answers,
    its tokenizer's codes of the real motion, would score.

    Tier D also gets MultiModality: in each repeat, ``mm_generations`` motions for each of the
    first ``mm_captions`` captions (the protocol's 100 x 30 costs 3,000 generations a repeat;
    0 leaves it out). ``time_length``: as :func:`_prompt`."""
    import hashlib

    from hvla_jax.tokenizer import api

    real_emb = evaluator.embed_motion(held.joints)
    text_emb = evaluator.embed_text(held.captions)
    results: dict = {
        "real": {"D": _as_dict(t2m.evaluate_t2m(text_emb, real_emb, real_emb, repeats=repeats))}
    }
    results["real"]["D"]["fid_noise_floor"] = t2m.fid_noise_floor(
        real_emb, repeats=repeats
    ).as_dict()
    results["real"]["D"]["fid_halves"] = results["real"]["D"]["fid_noise_floor"]
    results["reconstructed"] = {}
    seen_tokenizers = set()
    for name, (lm, tok) in models.items():
        clip_tokens = api.encode_many(tok, held.joints)
        tok_id = hashlib.sha1(np.ascontiguousarray(np.asarray(tok.codebook))).hexdigest()
        if tok_id not in seen_tokenizers:
            seen_tokenizers.add(tok_id)
            rec = [api.decode(tok, t) for t in clip_tokens]
            rec_emb = evaluator.embed_motion(rec)
            est = _as_dict(t2m.evaluate_t2m(text_emb, rec_emb, real_emb, repeats=repeats))
            est["fid_halves"] = t2m.fid_noise_floor(
                real_emb, gen=rec_emb, repeats=repeats
            ).as_dict()
            results["reconstructed"][name] = {"D": est}
        results[name] = {}
        for tier in tiers:
            if tier.endswith("A") and lm.vocab.num_parts != skeleton.NUM_PARTS:
                progress(f"{name}: tier {tier} needs part tokens; skipped")
                continue
            gens, mm, cond_metrics = [], [], []
            opts = dict(batch=batch, temperature=temperature, guidance=guidance,
                        guidance_steps=guidance_steps, time_length=time_length)  # fmt: skip
            for r in range(repeats):
                gen, conds = generate_for_tier(lm, tok, held, clip_tokens, tier, seed=r, **opts)
                gens.append(evaluator.embed_motion(gen))
                cond_metrics.append(conditional_metric(tier, gen, conds, held))
                if tier == "D" and mm_captions > 0:
                    mm.append(_multimodality_embeddings(
                        lm, tok, evaluator, held, clip_tokens, mm_captions, mm_generations,
                        seed=repeats + r, **opts))  # fmt: skip
                progress(f"{name} {tier}: repeat {r + 1}/{repeats}")
            est = t2m.evaluate_t2m(text_emb, gens, real_emb, repeats=repeats, mm_emb=mm or None)
            row = _as_dict(est)
            # at the noise floor's sample size (N/2 against N/2, the floor's own halves)
            row["fid_halves"] = t2m.fid_noise_floor(real_emb, gen=gens, repeats=repeats).as_dict()
            if cond_metrics and cond_metrics[0]:
                row.update(_as_dict(t2m.summarize(cond_metrics)))
            results[name][tier] = row
    return results


def _multimodality_embeddings(lm, tok, evaluator, held: HeldOut, clip_tokens, captions: int,
                              generations: int, *, seed: int, **opts) -> np.ndarray:  # fmt: skip
    """[C, G, D]: ``generations`` tier-D motions for each of the first ``captions`` captions."""
    c = min(captions, len(held.captions))
    if generations < 2:
        raise ValueError(
            f"mm_generations: MultiModality needs at least 2 a caption, got {generations}"
        )
    rows = [i for i in range(c) for _ in range(generations)]
    sub = HeldOut([held.joints[i] for i in rows], [held.captions[i] for i in rows], held.fps)
    gen, _ = generate_for_tier(lm, tok, sub, [clip_tokens[i] for i in rows], "D", seed=seed, **opts)
    emb = np.asarray(evaluator.embed_motion(gen))
    return emb.reshape(c, generations, -1)


def _as_dict(est: dict) -> dict:
    return {k: v.as_dict() for k, v in est.items()}


def to_markdown(results: dict, *, tiers: Sequence[str]) -> str:
    """The FID/Diversity/R-precision table (tier D) and the controllable-generation table."""

    def cell(row, key):
        if key not in row:
            return "-"
        v = row[key]
        return f"{v['mean']:.3f} ± {v['ci95']:.3f}"

    lines = ["| model | FID ↓ | FID, halves ↓ | Diversity → | R-precision top-1 ↑ | top-2 | top-3 | MM-Dist ↓ | MultiModality ↑ |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]  # fmt: skip
    named = [(n, rows) for n, rows in results.items() if n != "reconstructed"]
    rec = [(f"real, {n}'s tokenizer round trip", rows)
           for n, rows in results.get("reconstructed", {}).items()]  # fmt: skip
    for name, rows in named[:1] + rec + named[1:]:
        if "D" not in rows:
            continue
        r = rows["D"]
        lines.append(f"| {name} | {cell(r, 'fid')} | {cell(r, 'fid_halves')} | {cell(r, 'diversity')} | {cell(r, 'r_precision_top1')} | "
                     f"{cell(r, 'r_precision_top2')} | {cell(r, 'r_precision_top3')} | {cell(r, 'mm_dist')} | "
                     f"{cell(r, 'multimodality')} |")  # fmt: skip
    if "fid_noise_floor" in results.get("real", {}).get("D", {}):
        nf = results["real"]["D"]["fid_noise_floor"]
        lines.append(f"\nReal data's FID noise floor (one half of the held-out set against the other): "
                     f"{nf['mean']:.4f} ± {nf['ci95']:.4f}. It is the real row's \"FID, halves\": "
                     "compare it with the other rows' \"FID, halves\" (the generations for one "
                     "half's captions against the real motion of the other half, the same "
                     "sample size), not with \"FID\" (all against all, about half the "
                     "floor's finite-sample bias).")  # fmt: skip
    extra = [t for t in tiers if t != "D"]
    if extra:
        lines += ["", "| model | tier | FID ↓ | R-precision top-3 ↑ | condition error |",
                  "| --- | --- | ---: | ---: | ---: |"]  # fmt: skip
        for name, rows in named:
            for t in tiers:
                if t not in rows or name == "real":
                    continue
                r = rows[t]
                ck = next((k for k in r if k.endswith(("_mm", "_frames"))), None)
                lines.append(f"| {name} | {t} | {cell(r, 'fid')} | {cell(r, 'r_precision_top3')} | "
                             f"{(ck + ' ' + cell(r, ck)) if ck else '-'} |")  # fmt: skip
    return "\n".join(lines) + "\n"
