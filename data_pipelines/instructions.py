"""Instruction data for the language-motion model: tokenised clips, then packed Q/A batches.

Building (``hvla lm data``) encodes every clip of a dataset folder with a trained motion
tokenizer once, and writes a *token dataset* folder::

    tokens.npy          [sum T', P] int16   motion codes of all clips, concatenated
    tracks.npy          [sum T', 3, 3] f32  root / left-hand / right-hand trajectories
    headings.npy        [sum T'] f32        the body's facing angle at the same frames (turns a
                                            crop's tracks into the crop's axes; folders written
                                            before 2026-12-24 lack it, read with a warning)
    clips.jsonl         one row per clip: offset, steps, num_frames, fps, captions, quality,
                        source_id, meta (the dataset's splits)
    text_tokenizer.json the text tokenizer, trained on the task phrasings and the captions
                        of the training split (byte fallback covers any other text)
    info.json           format version, tokenizer workdir, data folder, num_codes, fpt

Training reads it through :class:`PackedBatches`: for step s the batch is a function of
(seed, s) alone, so a resumed run sees the batches an uninterrupted one would. Each row packs
several examples (``segment_ids`` keep them apart in attention; positions restart per
example); the loss mask covers answer tokens only.
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings
from collections.abc import Sequence

import numpy as np

from data_pipelines.dataset import MotionDataset, clip_split
from hvla_jax import tasks
from hvla_jax.clip import canonicalize
from hvla_jax.errors import MotionDataError
from hvla_jax.text_tokenizer import TextTokenizer
from hvla_jax.vocab import Vocabulary, for_text_tokenizer

FORMAT_VERSION = 1
FILES = ("info.json", "clips.jsonl", "tokens.npy", "tracks.npy", "text_tokenizer.json")


def build_token_dataset(
    data_dir: str | Sequence[str],
    tokenizer_workdir: str,
    out_dir: str,
    *,
    split_key: str = "split_random",
    max_text_pieces: int = 4000,
    batch_clips: int = 256,
    progress: bool = True,
) -> dict:
    """Encode every clip of ``data_dir`` with the tokenizer of ``tokenizer_workdir``.

    data_dir: one dataset folder, or several whose clips are joined, in the order given, into
    one token dataset (each clip keeps its own meta and splits; a clip without a split under
    the training run's split key counts as train, :func:`data_pipelines.dataset.clip_split`).
    Every folder must have the tokenizer's frame rate.
    """
    from hvla_jax.tokenizer import api
    from hvla_jax.tokenizer.runner import load_tokenizer

    dirs = [data_dir] if isinstance(data_dir, (str, os.PathLike)) else list(data_dir)
    if not dirs:
        raise ValueError("data_dir (--data): expected at least one dataset folder")
    if len({os.path.abspath(d) for d in dirs}) != len(dirs):
        raise ValueError(f"data_dir (--data): a folder is named twice in {[str(d) for d in dirs]}")
    datasets = [MotionDataset(d) for d in dirs]
    tok = load_tokenizer(tokenizer_workdir)
    # a whole-body tokenizer gives one stream of codes (the T2M-GPT-style baseline); the
    # vocabulary then has num_parts = 1 and the occlusion tasks are left out
    for d, ds in zip(dirs, datasets, strict=True):
        if abs(ds.fps - tok.fps) > 1e-6:
            raise MotionDataError(f"dataset fps {ds.fps} != tokenizer fps {tok.fps}", path=d)
    fpt = tok.frames_per_token
    os.makedirs(out_dir, exist_ok=True)
    rows, all_tokens, all_tracks, all_headings, skipped = [], [], [], [], []
    offset = 0
    order = [(k, i) for k, ds in enumerate(datasets) for i in range(len(ds))]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(order), desc="tokenising clips", unit="clip")
    for start in range(0, len(order), batch_clips):
        chunk = order[start : start + batch_clips]
        joints, keep = [], []
        for k, i in chunk:
            ds = datasets[k]
            j = ds.joints(i)
            if j.shape[0] < max(fpt, 2):
                skipped.append(
                    {"clip": i, "source_id": ds.index[i]["source_id"], "frames": int(j.shape[0])}
                    | ({"data_dir": os.path.abspath(dirs[k])} if len(dirs) > 1 else {})
                )
                continue
            joints.append(canonicalize(j))
            keep.append((k, i))
        toks = api.encode_many(tok, joints)
        for (k, i), j, t in zip(keep, joints, toks, strict=True):
            tr = tasks.compute_tracks(j, fpt)
            row = datasets[k].index[i]
            rows.append(
                {
                    "offset": offset,
                    "steps": int(t.shape[0]),
                    "num_frames": int(j.shape[0]),
                    "fps": float(row["fps"]),
                    "captions": list(row["captions"]),
                    "quality": row["quality"],
                    "source_id": row["source_id"],
                    "meta": row["meta"],
                }
            )
            all_tokens.append(t.astype(np.int16))
            all_tracks.append(np.moveaxis(tr, 0, 1))  # [T', 3, 3]
            all_headings.append(tasks.compute_headings(j, fpt))
            offset += t.shape[0]
        if bar is not None:
            bar.update(len(chunk))
    if bar is not None:
        bar.close()
    p = tok.codebook.shape[0]
    tokens = np.concatenate(all_tokens) if all_tokens else np.zeros((0, p), np.int16)
    tracks = np.concatenate(all_tracks) if all_tracks else np.zeros((0, 3, 3), np.float32)
    headings = np.concatenate(all_headings) if all_headings else np.zeros((0,), np.float32)
    train_captions = [
        c for r in rows if clip_split(r["meta"], split_key) == "train" for c in r["captions"]
    ]
    text = TextTokenizer.train(tasks.corpus_texts(train_captions), max_pieces=max_text_pieces)
    info = {
        "format_version": FORMAT_VERSION,
        "data_dir": os.path.abspath(dirs[0]),
        "data_dirs": [os.path.abspath(d) for d in dirs],
        "tokenizer_workdir": os.path.abspath(tokenizer_workdir),
        "num_codes": int(tok.codebook.shape[1]),
        "num_parts": int(p),
        "frames_per_token": fpt,
        "fps": float(tok.fps),
        "num_clips": len(rows),
        "num_steps": int(tokens.shape[0]),
        "text_split_key": split_key,
        "skipped": skipped,
    }
    np.save(os.path.join(out_dir, "tokens.npy"), tokens)
    np.save(os.path.join(out_dir, "tracks.npy"), tracks.astype(np.float32))
    np.save(os.path.join(out_dir, "headings.npy"), headings.astype(np.float32))
    with open(os.path.join(out_dir, "clips.jsonl"), "w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    with open(os.path.join(out_dir, "text_tokenizer.json"), "w") as f:
        f.write(text.to_json())
    with open(os.path.join(out_dir, "info.json"), "w") as f:
        json.dump(info, f, indent=2)
    return info


class TokenDataset:
    """A token dataset folder written by :func:`build_token_dataset`."""

    def __init__(self, path: str):
        self.path = str(path)
        if not os.path.isdir(self.path):
            raise MotionDataError("not a token dataset folder (does not exist)", path=self.path)
        for name in FILES:
            if not os.path.exists(os.path.join(self.path, name)):
                raise MotionDataError(
                    f"missing {name}; a token dataset holds {', '.join(FILES)} (make one with `hvla lm data`)",
                    path=self.path,
                )
        with open(os.path.join(self.path, "info.json")) as f:
            self.info = json.load(f)
        if self.info.get("format_version") != FORMAT_VERSION:
            raise MotionDataError(
                f"format_version {self.info.get('format_version')!r}, expected {FORMAT_VERSION}",
                path=os.path.join(self.path, "info.json"),
            )
        with open(os.path.join(self.path, "clips.jsonl")) as f:
            self.index = [json.loads(line) for line in f if line.strip()]
        self.tokens = np.load(os.path.join(self.path, "tokens.npy"), mmap_mode="r")
        self.tracks = np.load(os.path.join(self.path, "tracks.npy"), mmap_mode="r")
        self.headings = None
        hpath = os.path.join(self.path, "headings.npy")
        if os.path.exists(hpath):
            self.headings = np.load(hpath, mmap_mode="r")
        else:
            warnings.warn(
                f"{self.path}: no headings.npy (written before 2026-12-24): the tracks of a "
                "cropped clip stay in the whole clip's axes, not the crop's (rebuild with "
                "`hvla lm data` for track examples of long clips that match their motion)",
                stacklevel=2,
            )
        n = self.index[-1]["offset"] + self.index[-1]["steps"] if self.index else 0
        arrays = [("tokens.npy", self.tokens), ("tracks.npy", self.tracks)]
        if self.headings is not None:
            arrays.append(("headings.npy", self.headings))
        for name, arr in arrays:
            if arr.shape[0] != n:
                raise MotionDataError(
                    f"holds {arr.shape[0]} token steps but clips.jsonl indexes {n}",
                    path=os.path.join(self.path, name),
                )
        path = os.path.join(self.path, "text_tokenizer.json")
        with open(path) as f:
            self.text = TextTokenizer.from_json(f.read(), path=path)
        self.frames_per_token = int(self.info["frames_per_token"])
        self.num_codes = int(self.info["num_codes"])

    def __len__(self) -> int:
        return len(self.index)

    def vocabulary(self, text=None) -> Vocabulary:
        """The unified vocabulary over this dataset's text tokenizer (or another one)."""
        return for_text_tokenizer(
            text or self.text, num_codes=self.num_codes, num_parts=int(self.info["num_parts"])
        )

    def clip(self, i: int) -> tasks.TaskClip:
        r = self.index[i]
        a, b = r["offset"], r["offset"] + r["steps"]
        return tasks.TaskClip(
            tokens=np.asarray(self.tokens[a:b], np.int32),
            tracks=np.moveaxis(np.asarray(self.tracks[a:b], np.float32), 1, 0),
            num_frames=int(r["num_frames"]),
            fps=float(r["fps"]),
            captions=tuple(r["captions"]),
            frames_per_token=self.frames_per_token,
            headings=None if self.headings is None else np.asarray(self.headings[a:b], np.float32),
        )

    def indices(
        self,
        split: str | None = None,
        *,
        split_key: str = "split_random",
        quality: Sequence[str] | None = None,
        captioned_only: bool = False,
    ) -> list[int]:
        out = []
        for i, r in enumerate(self.index):
            if split is not None and clip_split(r["meta"], split_key) != split:
                continue
            if quality is not None and r["quality"] not in quality:
                continue
            if captioned_only and not r["captions"]:
                continue
            out.append(i)
        return out


def _has_caption(segments) -> bool:
    return any(not isinstance(s, str) and s[0] == "caption" and s[1] for s in segments)


def _reads_caption(ex: tasks.Example) -> bool:
    """Whether an example pairs its motion with the clip's caption (in the prompt or answer)."""
    return _has_caption(ex.prompt) or _has_caption(ex.answer)


CAPTION_CROPS = ("random", "start", "fit")
PACKINGS = ("carry", "drop")


class PackedBatches:
    """Deterministic packed batches of instruction examples.

    ``batch(step)`` -> dict of int32 arrays [B, L]: ``tokens`` (inputs), ``targets`` (the next
    token), ``loss_mask`` (1 where the target is an answer token), ``segment_ids`` (0 = padding,
    1, 2, ... one per packed example), ``positions`` (restarting at 0 per example).

    A clip longer than ``max_steps`` token steps is cropped at a random step; an example longer
    than L (rare; only with very long captions) is dropped and another drawn.

    caption_drop: fraction of clips whose captions are removed before the subtask is drawn (so
    one without a caption is); caption_blank: fraction of drawn examples with a caption in the
    prompt whose caption is emptied instead (the unconditional twin that caption guidance uses).

    caption_crop: where a clip longer than ``max_steps`` is cropped. "random" (the default): at
    a random step, whatever the example. "start": as "random", except that an example whose
    prompt or answer holds the clip's caption is made from the clip's first ``max_steps``
    steps instead (the same subtask and draws), since a caption describes its motion from the
    start; a random window would pair it with a motion that may begin mid-caption. "fit": as
    "start", except that such an example is made from the whole clip when it fits ``seq_len``
    (it is cropped to its first ``max_steps`` steps only when it does not): ``max_steps`` is sized
    for the longest subtask (an occluded motion in, the motion out), and a caption-to-motion
    example of a whole clip is about half that long, so "start" cuts away the later clauses of
    a caption ("walks, then squats" without the squat) that "fit" keeps.
    start_weight, start_steps: with ``start_weight`` != 1 each batch also holds ``loss_weight``
    (float32 [B, L]): 1 on answer targets, ``start_weight`` on the first ``start_steps`` token
    steps of an answer that opens with motion (its ``<Motion>`` tag and the next
    ``start_steps`` x P codes), 0 elsewhere. The model decides what motion it makes in those
    steps, and reads its prompt there most (:mod:`hvla_jax.lm.probe`); the weight gives them
    a larger share of the gradient.

    packing: what becomes of the example that does not fit the rest of a row. "carry" (the
    default): it opens the next row of the batch, so a batch discards at most one drawn
    example (the last row's). "drop": it is discarded and the next row draws afresh, as runs
    made before 2026-12-21 packed; a long example is then more often the one that does not
    fit, so long examples are under-sampled (on the shipped model's stage-2 data, 85% of the
    examples under 64 tokens were kept against 55% of those of 192 tokens or more).
    """

    def __init__(
        self,
        data: TokenDataset,
        indices: Sequence[int],
        *,
        vocab: Vocabulary,
        text,
        seq_len: int,
        batch_size: int,
        seed: int = 0,
        mixture: Sequence[tuple[str, float]] = tasks.DEFAULT_MIXTURE,
        caption_drop: float = 0.0,
        caption_blank: float = 0.0,
        max_steps: int | None = None,
        start_weight: float = 1.0,
        start_steps: int = 2,
        caption_crop: str = "random",
        packing: str = "carry",
    ):
        if not indices:
            raise ValueError(
                "instruction batches: no clips to sample from (check the split and quality filter)"
            )
        self.data, self.indices = data, list(indices)
        self.vocab, self.text = vocab, text
        self.seq_len, self.batch_size, self.seed = int(seq_len), int(batch_size), int(seed)
        self.mixture = tuple(mixture)
        tasks.mixture_weights(self.mixture)
        self.caption_drop = float(caption_drop)
        if not 0.0 <= caption_blank <= 1.0:
            raise ValueError(f"caption_blank {caption_blank}: expected a fraction in [0, 1]")
        self.caption_blank = float(caption_blank)
        if not (np.isfinite(start_weight) and start_weight > 0):
            raise ValueError(f"start_weight {start_weight}: expected a positive number")
        if int(start_steps) < 1:
            raise ValueError(f"start_steps {start_steps}: expected at least 1 token step")
        self.start_weight, self.start_steps = float(start_weight), int(start_steps)
        if caption_crop not in CAPTION_CROPS:
            raise ValueError(f"caption_crop {caption_crop!r}: expected one of {CAPTION_CROPS}")
        self.caption_crop = caption_crop
        if packing not in PACKINGS:
            raise ValueError(f"packing {packing!r}: expected one of {PACKINGS}")
        self.packing = packing
        # the longest example: an occluded motion in, the motion out (2 P ids per step), plus
        # text; tracks add 3 ids a step to 5
        p = int(data.info["num_parts"])
        self.max_steps = max_steps or max(1, (self.seq_len - 96) // (2 * p + 3))
        # and no longer than a <Time> token can say (600 frames, 30 s): a longer crop's duration
        # has no token, and tokenizing it would stop training
        fpt = int(data.frames_per_token)
        min_fps = min((float(r["fps"]) for r in data.index), default=20.0)
        longest = min(self.vocab.max_frames, int(self.vocab.max_deciseconds / 10 * min_fps))
        self.max_steps = min(self.max_steps, max(1, longest // fpt))
        self.dropped = 0

    def example(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, str]:
        for _ in range(100):
            i = self.indices[int(rng.integers(len(self.indices)))]
            full = clip = self.data.clip(i)
            start = 0
            if clip.steps > self.max_steps:
                start = int(rng.integers(clip.steps - self.max_steps + 1))
                clip = tasks.crop(clip, start, self.max_steps)
            dropped = bool(self.caption_drop and rng.random() < self.caption_drop)
            if dropped:
                clip = tasks.dataclasses.replace(clip, captions=())
            # "start": a crop that does not begin at step 0; "fit": any crop (from step 0 too:
            # the whole clip may fit the context)
            remake = (self.caption_crop == "start" and start > 0) or (
                self.caption_crop == "fit" and clip.steps < full.steps
            )
            before = rng.bit_generator.state if remake else None
            ex = tasks.sample_example(clip, rng, self.mixture)
            if remake and _reads_caption(ex):
                # the same subtask and draws on the clip's first steps (the crop's length and
                # captions are the same, so the same subtasks apply), or with "fit" on the whole
                # clip when its example fits the context
                ex = None
                if self.caption_crop == "fit":
                    rng.bit_generator.state = before
                    whole = tasks.sample_example(full, rng, self.mixture)
                    if _reads_caption(whole) and self._fits(whole):
                        ex = whole
                if ex is None:
                    rng.bit_generator.state = before
                    ex = tasks.sample_example(tasks.crop(full, 0, self.max_steps), rng,
                                              self.mixture)  # fmt: skip
            # (the draw only when blanking is on, so the example stream is otherwise unchanged)
            if self.caption_blank and _has_caption(ex.prompt):
                if rng.random() < self.caption_blank:
                    ex = dataclasses.replace(ex, prompt=tasks.without_caption(ex.prompt))
            prompt, answer = tasks.tokenize_example(ex, self.vocab, self.text)
            if len(prompt) + len(answer) <= self.seq_len + 1:
                return prompt, answer, ex.subtask
            self.dropped += 1
        raise ValueError(f"instruction batches: examples keep exceeding seq_len {self.seq_len}")

    def _fits(self, ex: tasks.Example) -> bool:
        try:  # a whole clip's duration may have no <Time> token (over 600 frames or 30 s)
            prompt, answer = tasks.tokenize_example(ex, self.vocab, self.text)
        except ValueError:
            return False
        return len(prompt) + len(answer) <= self.seq_len + 1

    def batch(self, step: int) -> dict[str, np.ndarray]:
        b, L = self.batch_size, self.seq_len
        out = {
            k: np.zeros((b, L), np.int32)
            for k in ("tokens", "targets", "loss_mask", "segment_ids", "positions")
        }
        weighted = self.start_weight != 1.0
        if weighted:
            out["loss_weight"] = np.zeros((b, L), np.float32)
        rng = np.random.default_rng([self.seed, int(step)])
        pending = None
        for row in range(b):
            used, seg = 0, 0
            if pending is None or self.packing == "drop":
                pending = self.example(rng)
            while True:
                prompt, answer, _ = pending
                seq = np.concatenate([prompt, answer])
                n = len(seq) - 1  # inputs seq[:-1] predict seq[1:]
                if used + n > L:
                    break
                seg += 1
                sl = slice(used, used + n)
                out["tokens"][row, sl] = seq[:-1]
                out["targets"][row, sl] = seq[1:]
                mask = np.zeros(n, np.int32)
                mask[len(prompt) - 1 :] = 1  # targets from the first answer token on
                out["loss_mask"][row, sl] = mask
                if weighted:
                    out["loss_weight"][row, sl] = tasks.target_weights(
                        prompt, answer, self.vocab, self.start_weight, self.start_steps
                    )
                out["segment_ids"][row, sl] = seg
                out["positions"][row, sl] = np.arange(n)
                used += n
                pending = self.example(rng)
        return out
