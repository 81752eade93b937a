"""``split_random`` for clips read from files, so that a folder build holds out val/test clips.

- HumanML3D roots with split files (``train.txt`` / ``val.txt`` / ``test.txt``): the split of
  a clip is the split file listing its motion's name (sub-span crops ``<name>#<start>-<end>``
  keep their file's split). Only listed motions are built, as the TFDS builder does; names
  listed in two split files are an error (they would leak held-out motion into training).
- Every other file source (AMASS, BVH, HumanML3D without split files): the split comes from a
  hash of the file's path relative to the root (any ``#segment`` suffix removed, so every
  segment of a file stays in one split), with the train/val/test proportions of the synthetic
  data (:data:`data_pipelines.synthetic.splits.RANDOM_FRACTIONS`, 0.8 / 0.1 / 0.1). The same
  file under the same root always gets the same split, whatever else is in the folder --
  except when no readable file falls in train (a handful of files): then all of them are
  train, as before, and the build report says so.

The TFDS file builders (:mod:`data_pipelines.tfds_builders`) split the same way, by
:func:`hashed_item_splits` on the files they list: a file is in the same split in both formats.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Iterable

from hvla_jax.clip import Clip, make_meta
from hvla_jax.errors import MotionDataError

SPLIT_KEY = "split_random"
_SALT = "file_split_random"


def file_key(source_id: str) -> str:
    """The file part of a source id: ``sub/take.bvh#2`` -> ``sub/take.bvh``."""
    return source_id.split("#", 1)[0]


def hashed_split(key: str) -> str:
    """train / val / test for ``key`` (a file path relative to its root), deterministically."""
    from data_pipelines.synthetic.splits import split_of

    h = hashlib.blake2b(f"{_SALT}:{file_key(key)}".encode(), digest_size=8).digest()
    return split_of(int.from_bytes(h, "little") / 2.0**64)  # the synthetic data's 0.8/0.1/0.1


def humanml3d_split_names(root: str | os.PathLike) -> dict[str, str] | None:
    """name -> split from a HumanML3D root's split files; None when it has none.

    Raises MotionDataError naming the files when a name is listed in two of them.
    """
    from data_pipelines import humanml3d

    root = humanml3d.find_root(root)
    out: dict[str, str] = {}
    clashes: list[str] = []
    available = humanml3d.available_splits(root)
    if not available:
        return None
    for split in available:
        for name in humanml3d.read_split(root, split):
            if name in out and out[name] != split:
                clashes.append(f"{name} ({out[name]}.txt and {split}.txt)")
            out[name] = split
    if clashes:
        shown = ", ".join(clashes[:5]) + (
            f" and {len(clashes) - 5} more" if len(clashes) > 5 else ""
        )
        raise MotionDataError(
            f"{len(clashes)} names are listed in more than one split file: {shown}", path=root
        )
    return out


def humanml3d_plan(
    root: str | os.PathLike,
) -> tuple[list[str], dict[str, str], list[str]] | None:
    """For a HumanML3D root with split files: (the items of every listed name, sorted by name;
    name -> split; the names on disk that no split file lists, which are not built). None
    for a root without split files.

    Listed names without a .npy stay items, so that reading them reports the missing file
    (as :func:`data_pipelines.humanml3d.list_items` does for one split).
    """
    from data_pipelines import humanml3d

    split_of = humanml3d_split_names(root)
    if split_of is None:
        return None
    on_disk = humanml3d.list_items(root)
    jdir = os.path.join(humanml3d.find_root(root), humanml3d.JOINTS_DIR)
    items = [os.path.join(jdir, f"{n}.npy") for n in sorted(split_of)]
    names = (os.path.basename(p).removesuffix(".npy") for p in on_disk)
    unlisted = [n for n in names if n not in split_of]
    return items, split_of, unlisted


def with_split(clip: Clip, split: str, key: str = SPLIT_KEY) -> Clip:
    """``clip`` with ``meta[key] = split`` (a split the reader already set is kept)."""
    meta = clip.meta_dict
    if key in meta:
        return clip
    meta[key] = split
    return clip.replace(meta=make_meta(meta))


def hashed_splits(clips: Iterable[Clip]) -> tuple[list[Clip], str | None]:
    """Clips stamped with :func:`hashed_split` of their source file, and a note for the report
    when no file fell in train (then every clip is train: a dataset needs train clips)."""
    clips = list(clips)
    splits = [hashed_split(c.source_id) for c in clips]
    note = None
    if clips and "train" not in splits:
        files = len({file_key(c.source_id) for c in clips})
        note = (
            f"none of the {files} readable files falls in the train split by its path hash; "
            "all are kept as train (no held-out clips)"
        )
        splits = ["train"] * len(clips)
    return [with_split(c, s) for c, s in zip(clips, splits, strict=True)], note


def hashed_item_splits(
    items: Iterable[str], key: Callable[[str], str]
) -> tuple[dict[str, list[str]], str | None]:
    """Items grouped by :func:`hashed_split` of ``key(item)`` (train, val, test, in that order;
    empty splits left out), and a note when no item falls in train (then all are train).

    This is :func:`hashed_splits` for a builder that must name its splits before it reads a
    file; ``key`` gives the id a clip read from the item would have (its path relative to the
    root, or a HumanML3D motion's name), so both give a file the same split.
    """
    from data_pipelines.synthetic.splits import RANDOM_FRACTIONS

    items = list(items)
    by_split: dict[str, list[str]] = {}
    for item in items:
        by_split.setdefault(hashed_split(key(item)), []).append(item)
    if items and "train" not in by_split:
        note = (
            f"none of the {len(items)} files falls in the train split by its path hash; "
            "all are kept as train (no held-out clips)"
        )
        return {"train": items}, note
    return {s: by_split[s] for s, _ in RANDOM_FRACTIONS if s in by_split}, None
