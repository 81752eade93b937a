"""Instruction tasks, the unified vocabulary, the text tokenizer and packed batches."""

import dataclasses
import json
import os

import numpy as np
import pytest

from hvla_jax import tasks
from hvla_jax import vocab as V
from hvla_jax.text_tokenizer import TextTokenizer

CAPTION = "a person walks forward, then turns left"


@pytest.fixture(scope="module")
def text():
    return TextTokenizer.train(tasks.corpus_texts([CAPTION, "someone waves with the right hand"]))


@pytest.fixture(scope="module")
def vocab(text):
    return V.for_text_tokenizer(text, num_codes=64)


def _clip(steps=12, captions=(CAPTION,), seed=0):
    rng = np.random.default_rng(seed)
    frames = steps * 4 - 2
    t = np.linspace(0, 1, frames)[:, None, None]
    joints = rng.normal(scale=0.2, size=(1, 15, 3)) + t * np.array([1.0, 0.5, 0.0])
    joints[..., 2] += 1.0
    return tasks.make_task_clip(rng.integers(0, 64, size=(steps, 5)), joints, 20.0, captions)


def test_59_subtasks_each_with_10_phrasings():
    assert tasks.count_subtasks() == 59
    assert len({s.name for s in tasks.SUBTASKS}) == 59
    for s in tasks.SUBTASKS:
        assert len(set(s.templates)) >= 10, s.name
        assert all("{" not in t for t in s.templates), s.name  # every slot filled
    families = {s.family for s in tasks.SUBTASKS}
    for f in (
        "occlusion_to_motion", "track_to_motion", "motion_to_track", "time_to_motion",
        "motion_to_time", "state_to_motion", "caption_to_motion", "motion_to_caption",
        "motion_to_state", "state_time_to_motion", "occlusion_caption_to_motion",
        "track_caption_to_motion", "state_track_caption_to_motion",
        "motion_time_caption_to_motion",
    ):  # fmt: skip
        assert f in families
    occl = [s for s in tasks.SUBTASKS if s.family == "occlusion_to_motion"]
    assert {s.name.split("/")[1] for s in occl} >= {
        "left_leg", "right_leg", "torso", "left_arm", "right_arm"
    }  # fmt: skip


def test_every_subtask_builds_and_tokenizes(vocab, text):
    clip = _clip()
    for s in tasks.SUBTASKS:
        ex = s.make(clip, np.random.default_rng(1))
        prompt, answer = tasks.tokenize_example(ex, vocab, text)
        assert prompt[0] == vocab.bos_id and prompt[-1] == vocab.answer_id
        assert answer[-1] == vocab.eos_id
        assert prompt.max() < vocab.size and answer.max() < vocab.size
        if answer[0] == vocab.open("Motion"):
            # the answer is the whole clip's motion, part k's code at position k
            body = answer[1:-2]
            assert answer[-2] == vocab.close("Motion")
            np.testing.assert_array_equal(vocab.ids_to_motion(body), clip.tokens)


def test_examples_are_deterministic_and_varied(vocab, text):
    clip = _clip()
    a = [tasks.sample_example(clip, np.random.default_rng([3, i])) for i in range(40)]
    b = [tasks.sample_example(clip, np.random.default_rng([3, i])) for i in range(40)]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(
            np.concatenate(tasks.tokenize_example(x, vocab, text)),
            np.concatenate(tasks.tokenize_example(y, vocab, text)),
        )
    assert len({x.subtask for x in a}) > 15


def test_uncaptioned_clip_gets_only_tasks_without_captions():
    clip = _clip(captions=())
    names = {tasks.sample_example(clip, np.random.default_rng(i)).subtask for i in range(300)}
    assert names and not any(tasks.get_subtask(n).needs_caption for n in names)
    with pytest.raises(ValueError, match="needs a captioned clip"):
        tasks.get_subtask("caption_to_motion/plain").make(clip, np.random.default_rng(0))


def test_one_stream_clip_gets_no_occlusion_and_a_clear_error():
    # a whole-body tokenizer's clip has one token column: nothing to hide part by part
    parts = _clip()
    one = dataclasses.replace(parts, tokens=parts.tokens[:, :1])
    occ = [s for s in tasks.SUBTASKS if s.needs_parts]
    assert occ and all(s.supports(parts) for s in occ)
    assert not any(s.supports(one) for s in occ)
    names = {tasks.sample_example(one, np.random.default_rng(i)).subtask for i in range(300)}
    assert names and not any(tasks.get_subtask(n).needs_parts for n in names)
    with pytest.raises(ValueError, match="one token stream"):
        occ[0].make(one, np.random.default_rng(0))


def test_occlusion_masks_exactly_the_named_parts(vocab):
    clip = _clip()
    ex = tasks.get_subtask("occlusion_to_motion/left_arm").make(clip, np.random.default_rng(0))
    (span,) = [s for s in ex.prompt if isinstance(s, tuple)]
    assert span[0] == "occlusion"
    occluded = span[1]
    assert (occluded[:, 3] == -1).all()
    np.testing.assert_array_equal(np.delete(occluded, 3, axis=1), np.delete(clip.tokens, 3, axis=1))
    ids = vocab.motion_ids(occluded)
    assert (ids.reshape(-1, 5)[:, 3] == vocab.masked_id).all()
    ex = tasks.get_subtask("occlusion_to_motion/legs").make(clip, np.random.default_rng(0))
    (span,) = [s for s in ex.prompt if isinstance(s, tuple)]
    assert (span[1][:, :2] == -1).all() and (span[1][:, 2:] >= 0).all()


def test_time_spans_in_frames_and_seconds(vocab, text):
    clip = _clip(steps=10)  # 38 frames at 20 fps = 1.9 s
    ex = tasks.get_subtask("motion_to_time/frames").make(clip, np.random.default_rng(0))
    _, answer = tasks.tokenize_example(ex, vocab, text)
    assert answer.tolist()[:3] == [vocab.open("Time"), vocab.frames_id(38), vocab.close("Time")]
    ex = tasks.get_subtask("motion_to_time/seconds").make(clip, np.random.default_rng(0))
    _, answer = tasks.tokenize_example(ex, vocab, text)
    assert answer[1] == vocab.deciseconds_id(19)
    assert vocab.token_name(answer[1]) == "<ds_19>"


def test_track_tokens_quantise_the_trajectory(vocab, text):
    clip = _clip()
    ex = tasks.get_subtask("motion_to_track/root").make(clip, np.random.default_rng(0))
    _, answer = tasks.tokenize_example(ex, vocab, text)
    bins = answer[1:-2] - vocab.track_offset
    assert answer[0] == vocab.open("Track") and ((bins >= 0) & (bins < vocab.track_bins)).all()
    back = V.ROOT_TRACK.dequantize(bins.reshape(-1, 3))
    step = 2 * V.ROOT_TRACK.extent / V.ROOT_TRACK.bins
    assert np.abs(back - clip.tracks[0]).max() <= step / 2 + 1e-6


def test_prefix_and_state_subtasks_use_the_clip(vocab):
    clip = _clip()
    for seed in range(10):
        ex = tasks.get_subtask("motion_to_motion/continue").make(clip, np.random.default_rng(seed))
        (span,) = [s for s in ex.prompt if isinstance(s, tuple)]
        n = span[1].shape[0]
        assert 1 <= n < clip.steps
        np.testing.assert_array_equal(span[1], clip.tokens[:n])
    ex = tasks.get_subtask("motion_to_state/before").make(clip, np.random.default_rng(2))
    (seg,) = [s for s in ex.prompt if isinstance(s, tuple)]
    (ans,) = ex.answer
    start = next(
        a for a in range(1, clip.steps) if np.array_equal(clip.tokens[a : a + len(seg[1])], seg[1])
    )
    np.testing.assert_array_equal(ans[1][0], clip.tokens[start - 1])


def test_vocabulary_layout_round_trips(vocab):
    ids = set()
    for tag in V.TAG_NAMES:
        ids |= {vocab.open(tag), vocab.close(tag)}
        assert vocab.token_name(vocab.open(tag)) == f"<{tag}>"
        assert vocab.token_name(vocab.close(tag)) == f"</{tag}>"
    assert min(ids) == vocab.text_size and len(ids) == 12
    tokens = np.random.default_rng(0).integers(0, 64, size=(7, 5))
    tokens[2, 4] = -1
    np.testing.assert_array_equal(vocab.ids_to_motion(vocab.motion_ids(tokens)), tokens)
    assert vocab.token_name(vocab.code_id(3, 17)) == "<m3_17>"
    assert vocab.token_name(vocab.size - 1) == f"<ds_{vocab.max_deciseconds}>"
    with pytest.raises(ValueError, match="not a code of part 1"):
        vocab.ids_to_motion([vocab.code_id(0, 1), vocab.code_id(0, 2), 0, 0, 0])
    with pytest.raises(ValueError, match="expected shape"):
        vocab.motion_ids(np.zeros((3, 4), int))
    with pytest.raises(ValueError, match="outside"):
        vocab.frames_id(vocab.max_frames + 1)


def test_text_tokenizer_round_trip(text):
    for s in [CAPTION, "Zoë jumps 3 times — très vite!\n\tthen  stops.", "", "日本語のテキスト"]:
        ids = text.encode(s)
        assert text.decode(ids) == s
    assert len(text.encode(CAPTION)) <= 10  # corpus words are single pieces
    again = TextTokenizer.from_json(text.to_json())
    assert again.encode(CAPTION) == text.encode(CAPTION)
    with pytest.raises(ValueError, match="kind 'hvla_text_tokenizer'"):
        TextTokenizer.from_json(json.dumps({"pieces": []}), path="x.json")


def test_mixture_validation():
    with pytest.raises(ValueError, match="unknown task family 'dance'"):
        tasks.mixture_weights([("dance", 1.0)])
    with pytest.raises(ValueError, match="every weight is zero"):
        tasks.mixture_weights([("caption_to_motion", 0.0)])
    clip = _clip()
    only = [("motion_to_time", 1.0)]
    names = {tasks.sample_example(clip, np.random.default_rng(i), only).subtask for i in range(20)}
    assert names == {"motion_to_time/frames", "motion_to_time/seconds"}


def _write_token_dataset(path, text, n=12, steps_of=None):
    from data_pipelines.instructions import FORMAT_VERSION

    os.makedirs(path, exist_ok=True)
    rng = np.random.default_rng(0)
    rows, toks, trs, heads, off = [], [], [], [], 0
    for i in range(n):
        steps = int(rng.integers(3, 30)) if steps_of is None else int(steps_of[i])
        clip = _clip(steps=steps, captions=(CAPTION,) if i % 2 else (), seed=i)
        toks.append(clip.tokens.astype(np.int16))
        trs.append(np.moveaxis(clip.tracks, 0, 1))
        heads.append(clip.headings)
        rows.append({"offset": off, "steps": steps, "num_frames": clip.num_frames, "fps": 20.0,
                     "captions": list(clip.captions), "quality": "synthetic", "source_id": f"c{i}",
                     "meta": {"split_random": "train" if i < 9 else "test"}})  # fmt: skip
        off += steps
    np.save(os.path.join(path, "tokens.npy"), np.concatenate(toks))
    np.save(os.path.join(path, "tracks.npy"), np.concatenate(trs))
    np.save(os.path.join(path, "headings.npy"), np.concatenate(heads))
    with open(os.path.join(path, "clips.jsonl"), "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in rows)
    with open(os.path.join(path, "text_tokenizer.json"), "w") as f:
        f.write(text.to_json())
    info = {
        "format_version": FORMAT_VERSION,
        "num_codes": 64,
        "num_parts": 5,
        "frames_per_token": 4,
    }
    with open(os.path.join(path, "info.json"), "w") as f:
        json.dump(info, f)


def test_packed_batches(tmp_path, text):
    from data_pipelines.instructions import PackedBatches, TokenDataset

    _write_token_dataset(tmp_path / "tok", text)
    data = TokenDataset(str(tmp_path / "tok"))
    vocab = data.vocabulary()
    train = data.indices("train")
    assert len(train) == 9 and len(data.indices("train", captioned_only=True)) == 4
    pb = PackedBatches(data, train, vocab=vocab, text=data.text, seq_len=256, batch_size=4, seed=1)
    b = pb.batch(5)
    again = PackedBatches(
        data, train, vocab=vocab, text=data.text, seq_len=256, batch_size=4, seed=1
    )
    for k, v in again.batch(5).items():
        np.testing.assert_array_equal(v, b[k])
    assert not np.array_equal(pb.batch(6)["tokens"], b["tokens"])
    seg, mask = b["segment_ids"], b["loss_mask"]
    assert (seg.max(axis=1) >= 1).all()
    assert ((mask == 1) <= (seg > 0)).all()  # no loss on padding
    for row in range(4):
        for s in range(1, seg[row].max() + 1):
            sl = seg[row] == s
            pos = b["positions"][row, sl]
            np.testing.assert_array_equal(pos, np.arange(sl.sum()))
            toks, tgts, m = b["tokens"][row, sl], b["targets"][row, sl], mask[row, sl]
            assert toks[0] == vocab.bos_id and tgts[-1] == vocab.eos_id
            np.testing.assert_array_equal(toks[1:], tgts[:-1])  # inputs are shifted targets
            # the loss starts at the first answer token (right after <Answer>) and runs to eos
            first = int(np.argmax(m))
            assert toks[first] == vocab.answer_id and m[first:].all() and not m[:first].any()
    with pytest.raises(ValueError, match="no clips"):
        PackedBatches(data, [], vocab=vocab, text=data.text, seq_len=256, batch_size=1)


def test_packing_carries_the_example_that_does_not_fit_to_the_next_row(tmp_path, text):
    from data_pipelines.instructions import PackedBatches, TokenDataset

    _write_token_dataset(tmp_path / "tok", text)
    data = TokenDataset(str(tmp_path / "tok"))
    train = data.indices("train")
    opts = dict(vocab=data.vocabulary(), text=data.text, seq_len=128, batch_size=6, seed=4)

    def packed(packing):
        pb = PackedBatches(data, train, packing=packing, **opts)
        drawn = []
        example = pb.example
        pb.example = lambda rng: drawn.append(example(rng)) or drawn[-1]
        b = pb.batch(2)
        segments = [
            b["tokens"][row, b["segment_ids"][row] == s]
            for row in range(6)
            for s in range(1, b["segment_ids"][row].max() + 1)
        ]
        return b, drawn, segments

    carry, drawn, segments = packed("carry")
    # every drawn example is packed, in the order drawn, but the last row's leftover
    assert len(segments) == len(drawn) - 1
    for seg, (prompt, answer, _) in zip(segments, drawn, strict=False):
        np.testing.assert_array_equal(seg, np.concatenate([prompt, answer])[:-1])
    drop, drawn_d, segments_d = packed("drop")
    assert len(segments_d) == len(drawn_d) - 6  # one discarded per row
    # the first row is the same either way; the second opens with the first row's leftover
    first = carry["segment_ids"][0] > 0
    np.testing.assert_array_equal(carry["tokens"][0], drop["tokens"][0])
    leftover = drawn[int(carry["segment_ids"][0].max())]
    assert first.sum() + len(leftover[0]) + len(leftover[1]) - 1 > 128  # it did not fit
    np.testing.assert_array_equal(segments[int(carry["segment_ids"][0].max())],
                                  np.concatenate(leftover[:2])[:-1])  # fmt: skip
    with pytest.raises(ValueError, match="packing 'fill'"):
        PackedBatches(data, train, packing="fill", **opts)


def test_start_weight_marks_the_first_token_steps_of_motion_answers(tmp_path, text):
    from data_pipelines.instructions import PackedBatches, TokenDataset

    _write_token_dataset(tmp_path / "tok", text)
    data = TokenDataset(str(tmp_path / "tok"))
    vocab = data.vocabulary()
    train = data.indices("train")
    opts = dict(vocab=vocab, text=data.text, seq_len=256, batch_size=4, seed=2)
    plain = PackedBatches(data, train, **opts).batch(3)
    assert "loss_weight" not in plain  # weight 1: batches as before
    b = PackedBatches(data, train, start_weight=4.0, start_steps=2, **opts).batch(3)
    for k, v in plain.items():  # the same examples; only the weights are added
        np.testing.assert_array_equal(b[k], v)
    w, mask, seg = b["loss_weight"], b["loss_mask"], b["segment_ids"]
    assert w.dtype == np.float32 and ((w > 0) == (mask == 1)).all()
    motion_answers = 0
    for row in range(4):
        for s in range(1, seg[row].max() + 1):
            sl = seg[row] == s
            m, tg, ws = mask[row, sl], b["targets"][row, sl], w[row, sl]
            first = int(np.argmax(m))
            if tg[first] != vocab.open("Motion"):
                np.testing.assert_array_equal(ws[first:], 1.0)  # a text answer: all plain
                continue
            motion_answers += 1
            # <Motion> and 2 steps of 5 codes at 4, the rest of the answer at 1
            np.testing.assert_array_equal(ws[first : first + 11], 4.0)
            np.testing.assert_array_equal(ws[first + 11 :], 1.0)
            assert (tg[first + 1 : first + 11] >= vocab.motion_offset).all()
    assert motion_answers > 0
    for bad in (dict(start_weight=0.0), dict(start_weight=float("nan")), dict(start_steps=0)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            PackedBatches(data, train, **opts, **bad)


def test_caption_crop_start_pairs_captions_with_the_clips_first_steps(tmp_path, text):
    from data_pipelines.instructions import PackedBatches, TokenDataset

    _write_token_dataset(tmp_path / "tok", text)
    data = TokenDataset(str(tmp_path / "tok"))
    vocab = data.vocabulary()
    train = data.indices("train")
    starts = {data.clip(i).tokens[:4].astype(np.int16).tobytes() for i in train}

    def motions(mixture, crop, n=40):
        idx = data.indices("train", captioned_only="caption" in mixture[0][0])
        pb = PackedBatches(data, idx, vocab=vocab, text=data.text, seq_len=256, batch_size=1,
                           mixture=mixture, max_steps=4, caption_crop=crop)  # fmt: skip
        out = []
        for k in range(n):
            ex = pb.example(np.random.default_rng([5, k]))[0:3]
            ids = np.concatenate(ex[:2])
            lo, hi = list(ids).index(vocab.open("Motion")), list(ids).index(vocab.close("Motion"))
            out.append(vocab.ids_to_motion(ids[lo + 1 : hi]).astype(np.int16).tobytes())
        return out

    captioned = (("caption_to_motion", 1.0), ("motion_to_caption", 1.0))
    rand, start = motions(captioned, "random"), motions(captioned, "start")
    assert all(m in starts for m in start)  # every captioned example: a clip's first 4 steps
    assert sum(m not in starts for m in rand) >= 10  # at random, most are not
    # examples without a caption are cropped as before, draw for draw
    uncaptioned = (("motion_to_time", 1.0), ("state_to_motion", 1.0))
    assert motions(uncaptioned, "random") == motions(uncaptioned, "start")
    with pytest.raises(ValueError, match="caption_crop 'end'"):
        PackedBatches(data, train, vocab=vocab, text=data.text, seq_len=256, batch_size=1,
                      caption_crop="end")  # fmt: skip


def test_caption_crop_fit_keeps_whole_clips_that_fit_the_context(tmp_path, text):
    from data_pipelines.instructions import PackedBatches, TokenDataset

    _write_token_dataset(tmp_path / "tok", text)
    data = TokenDataset(str(tmp_path / "tok"))
    vocab = data.vocabulary()
    captioned = data.indices("train", captioned_only=True)
    whole = {data.clip(i).tokens.astype(np.int16).tobytes() for i in captioned}
    starts = {data.clip(i).tokens[:4].astype(np.int16).tobytes() for i in captioned}
    assert max(data.clip(i).steps for i in captioned) > 4  # some clips are longer than the crop

    def answers(seq_len, crop, mixture=(("caption_to_motion", 1.0),), n=30):
        pb = PackedBatches(data, captioned, vocab=vocab, text=data.text, seq_len=seq_len,
                           batch_size=1, mixture=mixture, max_steps=4, caption_crop=crop)  # fmt: skip
        out = []
        for k in range(n):
            prompt, answer, _ = pb.example(np.random.default_rng([7, k]))
            ids = list(np.concatenate([prompt, answer]))
            lo, hi = ids.index(vocab.open("Motion")), ids.index(vocab.close("Motion"))
            codes = vocab.ids_to_motion(np.asarray(ids[lo + 1 : hi]))
            out.append((codes.astype(np.int16).tobytes(), len(prompt) + len(answer)))
        return out

    fit = answers(256, "fit")
    assert all(m in whole for m, _ in fit)  # the whole clip, not its first 4 steps
    assert sum(m not in starts for m, _ in fit) >= 10
    # a context too short for the whole clip: its first steps, as "start"
    short = answers(60, "fit")
    assert all(m in whole or m in starts for m, _ in short)
    assert all(n <= 61 for _, n in short) and any(m in starts and m not in whole for m, _ in short)
    # examples without a caption are cropped as before, draw for draw
    uncaptioned = (("motion_to_time", 1.0), ("state_to_motion", 1.0))
    assert answers(256, "fit", uncaptioned) == answers(256, "random", uncaptioned)


def test_caption_crop_fit_takes_the_whole_clip_when_the_crop_starts_at_step_0(tmp_path, text):
    # a clip of 23 steps against crops of 22: the random start is 0 in half of the draws, and
    # those kept the crop instead of trying the whole clip
    from data_pipelines.instructions import PackedBatches, TokenDataset

    _write_token_dataset(tmp_path / "tok", text, n=2, steps_of=[23, 23])
    data = TokenDataset(str(tmp_path / "tok"))
    vocab = data.vocabulary()
    (i,) = data.indices("train", captioned_only=True)
    pb = PackedBatches(data, [i], vocab=vocab, text=data.text, seq_len=384, batch_size=1,
                       mixture=(("caption_to_motion", 1.0),), caption_crop="fit")  # fmt: skip
    assert pb.max_steps == 22
    for k in range(24):
        prompt, answer, _ = pb.example(np.random.default_rng([3, k]))
        ids = list(np.concatenate([prompt, answer]))
        lo, hi = ids.index(vocab.open("Motion")), ids.index(vocab.close("Motion"))
        assert (hi - lo - 1) // 5 == 23, k


def test_long_clips_crop_to_what_a_time_token_can_say(tmp_path, text):
    # a <Time> token says at most 600 frames (150 steps of 4): a longer crop, or a long
    # whole clip tried by "fit", stopped training with "time: ... is outside [0, 600]"
    from data_pipelines.instructions import PackedBatches, TokenDataset

    _write_token_dataset(tmp_path / "tok", text, n=2, steps_of=[200, 200])
    data = TokenDataset(str(tmp_path / "tok"))
    vocab = data.vocabulary()
    (i,) = data.indices("train", captioned_only=True)
    for crop, seq_len in (("fit", 1100), ("start", 2200), ("random", 2200)):
        pb = PackedBatches(data, [i], vocab=vocab, text=data.text, seq_len=seq_len,
                           batch_size=1, caption_crop=crop,
                           mixture=(("caption_time_to_motion", 1.0),))  # fmt: skip
        assert pb.max_steps <= 150
        b = pb.batch(0)
        assert b["loss_mask"].sum() > 0, crop


def test_caption_blank_empties_some_captions_and_keeps_the_answers(tmp_path, text):
    from data_pipelines.instructions import PackedBatches, TokenDataset

    _write_token_dataset(tmp_path / "tok", text)
    data = TokenDataset(str(tmp_path / "tok"))
    vocab = data.vocabulary()
    captioned = data.indices("train", captioned_only=True)
    mix = (("caption_to_motion", 1.0),)
    opts = dict(vocab=vocab, text=data.text, seq_len=256, batch_size=1, mixture=mix)
    off = PackedBatches(data, captioned, seed=3, **opts)
    again = PackedBatches(data, captioned, seed=3, caption_blank=0.0, **opts)
    half = PackedBatches(data, captioned, seed=3, caption_blank=0.5, **opts)
    every = PackedBatches(data, captioned, seed=3, caption_blank=1.0, **opts)
    open_, close = vocab.open("Caption"), vocab.close("Caption")

    def caption_len(prompt):  # ids between the caption tags
        p = list(prompt)
        return p.index(close) - p.index(open_) - 1

    lens = {"off": [], "half": [], "every": []}
    for k in range(40):

        def rng(k=k):  # the same draws for every pool
            return np.random.default_rng([9, k])

        p0, a0, _ = off.example(rng())
        np.testing.assert_array_equal(again.example(rng())[0], p0)  # 0 leaves the stream as it was
        for name, pb in (("off", off), ("half", half), ("every", every)):
            p, a, sub = pb.example(rng())
            assert sub.startswith("caption_to_motion")
            lens[name].append(caption_len(p))
            np.testing.assert_array_equal(a, a0)  # the same motion answer, captioned or not
    assert min(lens["off"]) > 0 and max(lens["every"]) == 0
    blanked = sum(n == 0 for n in lens["half"])
    assert 8 <= blanked <= 32
    with pytest.raises(ValueError, match="caption_blank"):
        PackedBatches(data, captioned, caption_blank=1.5, **opts)


def test_token_dataset_errors(tmp_path, text):
    from data_pipelines.instructions import TokenDataset
    from hvla_jax.errors import MotionDataError

    with pytest.raises(MotionDataError, match="does not exist"):
        TokenDataset(str(tmp_path / "nope"))
    _write_token_dataset(tmp_path / "tok", text)
    np.save(tmp_path / "tok" / "tracks.npy", np.zeros((3, 3, 3), np.float32))
    with pytest.raises(MotionDataError, match="tracks.npy.*token steps"):
        TokenDataset(str(tmp_path / "tok"))


def test_without_caption_empties_only_the_caption_spans():
    track = tasks.track_span(np.zeros((3, 3), np.float32), 0)
    segs = ("make ", tasks.caption_span("a person waves"), " along ", track)
    twin = tasks.without_caption(segs)
    assert twin[0] == "make " and twin[1] == ("caption", "") and twin[2] == " along "
    assert twin[3] is track
