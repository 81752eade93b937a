"""Success rates on the egocentric vision tasks: the seed's vision table, regenerated in simulation.

For every held-out scene of the vision dataset, the model generates a motion from the scene's
instruction and head-camera image; the motion is decoded by the motion tokenizer and judged by
the task's success criterion (:func:`hvla_jax.vision.tasks.success`, computed from the motion
and the scene). Columns, per task:

* ``scripted``: the scripted motion itself (the criterion's ceiling on this data);
* ``scripted_tokenized``: the scripted motion after a tokenizer round trip (the ceiling for any
  model that speaks in these tokens);
* ``vision``: the adapted model given the image;
* ``no_image``: the same model given a blank image (the text-only model: it knows the task
  but not where the object is, so it should fail where the position matters);
* ``language_model``: the frozen language model alone, without the adapter, given the
  instruction as a caption (what the model was before vision fine-tuning: does the adapter
  add to it, or take away?);
* ``true_position`` (adapters with position tokens): the same model with its position
  tokens made from the scene's recorded object positions instead of the head's prediction:
  what perfect sight of where the objects are would give this adapter;
* ``vision_physics`` (with a ``track_fn``, i.e. a tracking controller): the criterion on the
  G1's simulated keypoints while it tracks the ``vision`` motion (retargeted), mapped back to
  the scene's human scale.

Beside them, ``fixed_motion_floor`` per task: the success rate of the best single motion
(one of the held-out scenes' scripted motions, scored on the task's other scenes:
:func:`hvla_jax.vision.tasks.fixed_motion_floor`, paired). A model blind to the scene can at
best make one motion per task, so this is what ignoring the image can reach; it is an
optimistic floor (the best motion is picked on these very scenes).

Each rate comes with its number of trials and a 95% Wilson interval. Free of I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

from hvla_jax import skeleton
from hvla_jax.vision import tasks as vtasks

COLUMNS = ("scripted", "scripted_tokenized", "vision", "no_image")
TRUE_POSITION = "true_position"
LANGUAGE_MODEL = "language_model"
PHYSICS = "vision_physics"


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return (0.0, 0.0)
    p = successes / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, centre - half), min(1.0, centre + half))


def _judge(scene, joints, fps, row: dict[str, Any], column: str) -> bool:
    """The criterion's verdict for ``column``; its measured quantities go to
    ``row['measures'][column]`` (non-finite ones, e.g. no foot ever over a hurdle, as None)."""
    joints = np.asarray(joints)
    ok, measured = vtasks.success(scene, joints, fps)
    pelvis = joints[:, skeleton.ROOT, :2]
    measured = {
        **measured,
        # task-agnostic: how long the motion is and how far it goes (m)
        "seconds": (len(joints) - 1) / fps,
        "pelvis_travel": float(np.linalg.norm(pelvis[-1] - pelvis[0])),
    }
    row.setdefault("measures", {})[column] = {
        k: (float(v) if math.isfinite(float(v)) else None) for k, v in measured.items()
    }
    return bool(ok)


def is_adapter(model) -> bool:
    """A vision adapter (a :class:`~hvla_jax.vision.runner.VisionLM`), not a language model."""
    return hasattr(model, "visual_tokens")


def language_model_of(vlm):
    """The frozen language model inside a vision adapter, alone (its ``lm`` subtree); a
    language model is its own."""
    from hvla_jax.lm.runner import LanguageMotionModel

    if not is_adapter(vlm):
        return vlm
    return LanguageMotionModel(
        params=vlm.params["lm"], cfg=vlm.cfg, vocab=vlm.vocab, text=vlm.text,
        frames_per_token=vlm.frames_per_token, fps=vlm.fps,
    )  # fmt: skip


def evaluate(
    vlm,
    tokenizer,
    examples: Sequence[dict[str, Any]],
    rng: jax.Array,
    *,
    batch_size: int = 32,
    max_steps: int = 50,
    temperature: float = 1.0,
    top_k: int = 0,
    top_p: float = 1.0,
    progress=None,
    track_fn=None,
    image_guidance: float = 1.0,
    guidance: float = 1.0,
) -> dict[str, Any]:
    """{'per_task': {task: {column: {rate, successes, n, ci95}}}, 'overall': {...}, 'trials': [...]}.

    vlm: a vision adapter, or a language model alone (then only the ``scripted``,
    ``scripted_tokenized`` and ``language_model`` columns, the last drawn as an adapter over
    that model would draw it, so the two evaluations' ``language_model`` columns agree).

    examples: dicts with 'scene' (a Scene), 'instruction', 'image' [H, W, 3] uint8 and 'joints'
    (the scripted motion). progress: an optional callable(n_done) for a progress bar.
    track_fn: optional ``[joints [T_i, 15, 3]] -> ([keypoints [T'_i, 15, 3] at human scale, or
    None where the robot did not finish], fps)`` of the robot in physics, for all motions at
    once (adds the ``vision_physics`` column).
    image_guidance: guidance on the image for the columns that see one (``vision``, the true
    positions): :func:`~hvla_jax.vision.runner.generate_motions`; ``no_image`` stays unguided.
    guidance: guidance on the instruction, for every generated column.
    """
    from hvla_jax.lm import generation
    from hvla_jax.tokenizer import api
    from hvla_jax.vision.runner import blank_images, generate_motions, position_rows

    adapter = is_adapter(vlm)
    if track_fn is not None and not adapter:
        raise ValueError("track_fn: the physics column tracks the vision motions; needs an adapter")
    frozen = language_model_of(vlm)

    fps = float(tokenizer.fps)
    trials: list[dict[str, Any]] = []
    generated: list[tuple[int, np.ndarray]] = []
    size = int(np.asarray(examples[0]["image"]).shape[0])
    for lo in range(0, len(examples), batch_size):
        chunk = list(examples[lo : lo + batch_size])
        n = len(chunk)
        pad = chunk + [chunk[-1]] * (batch_size - n)  # one batch shape: one compilation
        texts = [e["instruction"] for e in pad]
        images = np.stack([np.asarray(e["image"], np.uint8) for e in pad])
        rng, k1, k2 = jax.random.split(rng, 3)
        opts = dict(max_steps=max_steps, temperature=temperature, top_k=top_k, top_p=top_p,
                    guidance=guidance)  # fmt: skip
        with_image = blank = oracle = None
        if adapter:
            with_image = generate_motions(vlm, texts, images, k1, image_guidance=image_guidance,
                                          **opts)  # fmt: skip
            blank = generate_motions(vlm, texts, blank_images(batch_size, size), k2, **opts)
        if adapter and vlm.vcfg.position_tokens:
            rows = position_rows([e["scene"] for e in pad])
            true = rows["target_position"]
            if vlm.vcfg.position_objects:
                true = (rows["object_positions"], rows["object_present"])
            rng, k3 = jax.random.split(rng)
            oracle = generate_motions(vlm, texts, images, k3, true_positions=true,
                                      image_guidance=image_guidance, **opts)  # fmt: skip
        # a key off the main chain, so the other columns draw as they did before this one
        k4 = jax.random.fold_in(k1, 1)
        alone = generation.generate_answers(
            frozen, [generation.caption_prompt(t) for t in texts], k4, kind="motion", **opts
        )
        alone = [generation.answer_to_motion(frozen, a) for a in alone]
        scripted_tok = api.encode_many(tokenizer, [e["joints"] for e in chunk])
        for i, e in enumerate(chunk):
            scene = e["scene"]
            row: dict[str, Any] = {
                "task": scene.task, "seed": int(scene.seed), "instruction": e["instruction"],
            }  # fmt: skip
            motions = {
                "scripted": e["joints"],
                "scripted_tokenized": api.decode(tokenizer, scripted_tok[i]),
            }
            if adapter:
                motions["vision"] = api.decode(tokenizer, with_image[i])
                motions["no_image"] = api.decode(tokenizer, blank[i])
            if oracle is not None:
                motions[TRUE_POSITION] = api.decode(tokenizer, oracle[i])
            motions[LANGUAGE_MODEL] = api.decode(tokenizer, alone[i])
            for column, joints in motions.items():
                row[column] = _judge(scene, joints, fps, row, column)
            if track_fn is not None:
                generated.append((len(trials), api.decode(tokenizer, with_image[i])))
            trials.append(row)
        if progress is not None:
            progress(n)
    floor = vtasks.fixed_motion_floor([e["scene"] for e in examples],
                                      [np.asarray(e["joints"]) for e in examples], fps,
                                      paired=True)  # fmt: skip
    if track_fn is not None:
        kps, kp_fps = track_fn([j for _, j in generated])
        for (row, _), kp in zip(generated, kps, strict=True):
            # None: the robot fell / lost track / could not track it: not done in physics
            r = trials[row]
            r[PHYSICS] = kp is not None and _judge(examples[row]["scene"], kp, kp_fps, r, PHYSICS)
    return {**summarize(trials), "fixed_motion_floor": floor}


def _columns(trials) -> tuple[str, ...]:
    every = (*COLUMNS, TRUE_POSITION, LANGUAGE_MODEL, PHYSICS)
    return tuple(c for c in every if trials and c in trials[0])


def summarize(trials: Sequence[dict[str, Any]]) -> dict[str, Any]:
    cols = _columns(trials)

    def rates(rows):
        out = {}
        for c in cols:
            s = int(sum(bool(r[c]) for r in rows))
            out[c] = {"rate": s / max(len(rows), 1), "successes": s, "n": len(rows),
                      "ci95": list(wilson(s, len(rows)))}  # fmt: skip
        return out

    def medians(rows):
        # per column and measured quantity: the median over the trials that measured it
        out: dict[str, dict[str, float | None]] = {}
        for c in cols:
            vals: dict[str, list[float]] = {}
            for r in rows:
                for k, v in r.get("measures", {}).get(c, {}).items():
                    vals.setdefault(k, [])
                    if v is not None:
                        vals[k].append(v)
            if vals:
                out[c] = {k: (float(np.median(v)) if v else None) for k, v in vals.items()}
        return out

    per_task, measures = {}, {}
    for task in vtasks.TASKS:
        rows = [r for r in trials if r["task"] == task]
        if rows:
            per_task[task] = rates(rows)
            measures[task] = medians(rows)
    return {"per_task": per_task, "overall": rates(trials), "measures": measures,
            "trials": list(trials)}  # fmt: skip


def markdown(result: dict[str, Any], title: str = "Vision tasks: success rate") -> str:
    """The seed's vision table (tasks as rows here), rates in % with trials and 95% CI."""
    cols = _columns(result["trials"])
    floor = result.get("fixed_motion_floor") or {}
    head = ["task", "trials", *cols, *(["best fixed motion"] if floor else [])]
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]

    def cells(r):
        return [f"{100 * r[c]['rate']:.0f}% ({100 * r[c]['ci95'][0]:.0f}–{100 * r[c]['ci95'][1]:.0f})"
                for c in cols]  # fmt: skip

    def floor_cell(task):
        f = floor.get(task)
        return [] if not floor else ["—" if f is None else f"{100 * f['rate']:.0f}%"]

    for task, r in result["per_task"].items():
        lines.append(f"| {task} | {r['scripted']['n']} | "
                     + " | ".join(cells(r) + floor_cell(task)) + " |")  # fmt: skip
    o = result["overall"]
    if floor:  # the floor over all trials: each task's best fixed motion, trial-weighted
        s = sum(f["successes"] for f in floor.values())
        n = sum(f["trials"] for f in floor.values())
        overall_floor = [f"{100 * s / max(n, 1):.0f}%"]
    else:
        overall_floor = []
    lines.append(f"| **all** | {o['scripted']['n']} | " + " | ".join(cells(o) + overall_floor)
                 + " |")  # fmt: skip
    if floor:
        lines += ["", "Best fixed motion: the task's best single held-out scripted motion, "
                  "scored on the task's other scenes (what a model blind to the scene can "
                  "reach; `hvla_jax.vision.tasks.fixed_motion_floor`)."]  # fmt: skip
    measures = result.get("measures") or {}
    if measures:
        # why trials fail: each criterion's measured quantities, median over the task's trials
        lines += ["", "Measured quantities, median over each task's trials (criteria: "
                  "`hvla_jax.vision.tasks.CRITERIA`; — where none was finite):", "",
                  "| task | quantity | " + " | ".join(cols) + " |",
                  "|" + " --- |" * (len(cols) + 2)]  # fmt: skip
        for task, by_col in measures.items():
            names = list(next(iter(by_col.values()), {}))
            for k in names:
                vals = [by_col.get(c, {}).get(k) for c in cols]
                cells_k = ["—" if v is None else f"{v:.3g}" for v in vals]
                lines.append(f"| {task} | {k} | " + " | ".join(cells_k) + " |")
    return "\n".join(lines) + "\n"
