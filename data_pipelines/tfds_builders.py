"""TFDS builders for motion data, written as ArrayRecord (no TensorFlow needed).

Builders: :class:`HumanML3DJoints`, :class:`AmassJoints`, :class:`BvhMotion` read your local
copy of the data from the manual dir; :class:`SyntheticMotion` generates clips with
:func:`data_pipelines.synthetic.generate_clips`. Build and read back::

    import tensorflow_datasets as tfds
    from data_pipelines import tfds_builders as tb

    builder = tb.BvhMotion(data_dir="~/tensorflow_datasets")   # file_format="array_record"
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(manual_dir="/data/my_bvh")
    )
    ds = builder.as_data_source(split="train")
    clip = tb.clip_from_example(ds[0])

(or ``tb.make_builder("bvh", data_dir=..., manual_dir=...)`` and ``tb.download_config()``).

Reader options go in the builder config, which names the on-disk variant: pass
``fps=30.0`` or ``reader_options={"scale": "cm"}`` (or ``config=MotionConfig(...)``) to the
constructor. Synthetic: ``SyntheticMotion(num_clips=256, seed=1, fps=20.0, ...)``.

Features per example: ``joints`` [T, 15, 3] float32 (metres, z up, our joint order), ``fps``,
``captions`` (a sequence of text; empty = unlabeled), ``source_id``, ``quality``, ``meta``
(a JSON object).

Splits: HumanML3D roots with split files (train.txt / val.txt / test.txt) give those splits.
Every other file source (AMASS, BVH, HumanML3D without split files) holds out val / test files
by a hash of the file's path, as the folder format of ``hvla data build`` does
(:mod:`data_pipelines.file_splits`: the same file lands in the same split in both; 0.8 / 0.1 /
0.1; when no file falls in train, all are train and ``metadata["split_note"]`` says so). Each
example's ``meta["split_random"]`` names its split.
SyntheticMotion puts each clip in the split of its ``meta["split_random"]`` (train / val /
test, as the folder dataset of the same clips does); a split without clips is left out.

Bad files are skipped, never silently: each is logged with ``logging.warning`` and listed in
the dataset's metadata (``builder.info.metadata["bad_files"]``: split, path and error, saved
in ``metadata.json`` beside the data). A split in which no file could be read raises
MotionDataError listing every error.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import logging
import os
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import tensorflow_datasets as tfds
from etils import epath

from data_pipelines import file_splits, humanml3d, sources
from hvla_jax import skeleton
from hvla_jax.clip import Clip, make_meta
from hvla_jax.errors import MotionDataError

try:  # written alongside this module; the file-based builders do not need it
    from data_pipelines.synthetic import generate_clip, generate_clips
    from data_pipelines.synthetic import splits as synthetic_splits
except ImportError as _e:  # pragma: no cover - depends on the checkout
    generate_clip = generate_clips = synthetic_splits = None
    _SYNTHETIC_IMPORT_ERROR: ImportError | None = _e
else:
    _SYNTHETIC_IMPORT_ERROR = None

log = logging.getLogger(__name__)

VERSION = tfds.core.Version("1.1.0")  # the file builders'
FILE_FORMAT = "array_record"


def motion_features() -> tfds.features.FeaturesDict:
    """The feature spec shared by every builder here."""
    return tfds.features.FeaturesDict(
        {
            "joints": tfds.features.Tensor(shape=(None, skeleton.NUM_JOINTS, 3), dtype=np.float32),
            "fps": tfds.features.Scalar(dtype=np.float32),
            "captions": tfds.features.Sequence(tfds.features.Text()),
            "source_id": tfds.features.Text(),
            "quality": tfds.features.Text(),
            "meta": tfds.features.Text(),
        }
    )


def _json(v: Any) -> Any:
    """NumPy values in meta (from generators that skip make_meta's conversion) as JSON."""
    if isinstance(v, np.ndarray | np.generic):
        return v.tolist()
    raise TypeError(f"meta value {v!r} of type {type(v).__name__} is not JSON-serialisable")


def clip_to_example(clip: Clip) -> dict[str, Any]:
    """A Clip as a feature dict for :func:`motion_features`."""
    return {
        "joints": np.asarray(clip.joints, np.float32),
        "fps": np.float32(clip.fps),
        "captions": list(clip.captions),
        "source_id": clip.source_id,
        "quality": clip.quality,
        "meta": json.dumps(clip.meta_dict, sort_keys=True, default=_json),
    }


def _text(v: Any) -> str:
    return v.decode("utf-8") if isinstance(v, bytes) else str(v)


def clip_from_example(example: dict[str, Any]) -> Clip:
    """A Clip from one example of ``builder.as_data_source(split)`` (text comes back as bytes)."""
    joints = np.asarray(example["joints"], np.float32)
    if joints.ndim != 3 or joints.shape[1:] != (skeleton.NUM_JOINTS, 3):
        raise MotionDataError(f"expected [T, 15, 3], got {list(joints.shape)}", field="joints")
    # The stored fps is float32; round so that 29.97 comes back as 29.97, not 29.969999...
    fps = float(np.float32(example["fps"]))
    fps = float(f"{fps:.6g}")
    return Clip(
        joints=joints,
        fps=fps,
        captions=tuple(_text(c) for c in example["captions"]),
        source_id=_text(example["source_id"]),
        quality=_text(example["quality"]),
        meta=make_meta(json.loads(_text(example["meta"]) or "{}")),
    )


# --------------------------------------------------------------------------------------------
# Configs


@dataclasses.dataclass(eq=False)
class MotionConfig(tfds.core.BuilderConfig):
    """Options of a file-based builder.

    fps: target frame rate of the clips.
    quality: "mocap" | "video" | "synthetic", stored with every clip.
    reader_options: extra keyword options of the source's read_item, as sorted (key, value)
      pairs: e.g. (("scale", "cm"), ("up_axis", "z")) for BVH, (("skeleton_map", "smplh"),)
      for AMASS (a built-in map name or a JSON map path).
    """

    fps: float = sources.DEFAULT_FPS
    quality: str = "mocap"
    reader_options: tuple[tuple[str, Any], ...] = ()


def make_motion_config(
    fps: float = sources.DEFAULT_FPS,
    quality: str = "mocap",
    reader_options: dict[str, Any] | None = None,
) -> MotionConfig:
    """A config named after its options (so each variant has its own folder)."""
    opts = tuple(sorted((reader_options or {}).items()))
    name = f"fps{fps:g}".replace(".", "p")
    if quality != "mocap":
        name += f"_{quality}"
    if opts:
        digest = hashlib.sha1(json.dumps(opts, default=str).encode()).hexdigest()[:8]
        name += f"_opts{digest}"
    desc = f"{fps:g} fps, quality {quality}" + (f", reader options {dict(opts)}" if opts else "")
    return MotionConfig(name=name, description=desc, fps=fps, quality=quality, reader_options=opts)


@dataclasses.dataclass(eq=False)
class SyntheticConfig(tfds.core.BuilderConfig):
    """num_clips, seed and fps passed to ``generate_clips``."""

    num_clips: int = 256
    seed: int = 0
    fps: float = sources.DEFAULT_FPS


def make_synthetic_config(num_clips: int, seed: int = 0, fps: float = sources.DEFAULT_FPS):
    name = f"n{num_clips}_seed{seed}_fps{fps:g}".replace(".", "p")
    return SyntheticConfig(
        name=name,
        description=f"{num_clips} synthetic clips, seed {seed}, {fps:g} fps",
        num_clips=int(num_clips),
        seed=int(seed),
        fps=float(fps),
    )


def _registered(configs: list[Any], config: tfds.core.BuilderConfig) -> tfds.core.BuilderConfig:
    """The class's own config object when one has ``config``'s name (names encode every option;
    TFDS refuses a new object under a registered name)."""
    return next((c for c in configs if c.name == config.name), config)


# --------------------------------------------------------------------------------------------
# Builders


class _LocalModuleBuilder(tfds.core.GeneratorBasedBuilder, skip_registration=True):
    """Builders defined in this plain module, not in a TFDS dataset package."""

    @tfds.core.utils.classproperty
    @classmethod
    def code_path(cls) -> epath.Path | None:
        # TFDS 4.9's own code_path consults the importlib_resources backport, which is not
        # installed (nor needed) on Python >= 3.9; the defining file is all it looks for.
        try:
            return epath.Path(inspect.getfile(cls))
        except (TypeError, OSError):
            return None


class _FileMotionBuilder(_LocalModuleBuilder, skip_registration=True):
    """Shared machinery: list the manual dir with a Source, read every item, report bad ones."""

    SOURCE: str = ""
    DESCRIPTION: str = ""
    VERSION = VERSION
    RELEASE_NOTES = {
        "1.0.0": "Initial release (every file in train, unless HumanML3D split files).",
        "1.1.0": "val / test held out by a hash of each file's path, as the folder format.",
    }
    BUILDER_CONFIGS = [make_motion_config()]

    def __init__(
        self,
        *,
        fps: float | None = None,
        quality: str | None = None,
        reader_options: dict[str, Any] | None = None,
        config: str | tfds.core.BuilderConfig | None = None,
        manual_dir: str | os.PathLike | None = None,
        **kwargs: Any,
    ):
        # Reading from manual_dir directly (instead of DownloadConfig's) lets the CLI build
        # from a path without TFDS's download folder conventions.
        self._manual_dir_override = None if manual_dir is None else os.fspath(manual_dir)
        if config is None and (fps is not None or quality is not None or reader_options):
            config = make_motion_config(
                sources.DEFAULT_FPS if fps is None else fps, quality or "mocap", reader_options
            )
            config = _registered(self.BUILDER_CONFIGS, config)
        elif config is not None and (fps is not None or quality is not None or reader_options):
            raise ValueError("pass either config= or fps/quality/reader_options, not both")
        kwargs.setdefault("file_format", FILE_FORMAT)
        super().__init__(config=config, **kwargs)

    def _info(self) -> tfds.core.DatasetInfo:
        # dataset_info_from_configs() needs a TFDS package folder; this module is not one.
        return tfds.core.DatasetInfo(
            builder=self,
            description=self.DESCRIPTION,
            features=motion_features(),
            homepage=None,
            metadata=tfds.core.MetadataDict(),
        )

    def _root(self, dl_manager: tfds.download.DownloadManager) -> str:
        if self._manual_dir_override is None:
            return os.fspath(dl_manager.manual_dir)
        if not os.path.exists(self._manual_dir_override):
            raise MotionDataError("manual dir does not exist", path=self._manual_dir_override)
        return self._manual_dir_override

    def _split_items(self, root: str) -> dict[str, list[str]]:
        items = sources.get_source(self.SOURCE).list_items(root)
        return self._hashed(items, lambda item: sources.source_id_for(item, root))

    def _hashed(self, items: list[str], key: Callable[[str], str]) -> dict[str, list[str]]:
        splits, note = file_splits.hashed_item_splits(items, key)
        self.info.metadata["split_random"] = "file path hash"
        if note:
            self.info.metadata["split_note"] = note
            log.warning("%s: %s", self.name, note)
        return splits

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        root = self._root(dl_manager)
        self.info.metadata["source"] = self.SOURCE
        self.info.metadata["bad_files"] = []
        self.info.metadata["split_random"] = "split files"
        return {
            split: self._generate_examples(items, root, split)
            for split, items in self._split_items(root).items()
        }

    def _read_options(self) -> dict[str, Any]:
        cfg: MotionConfig = self.builder_config
        return {"fps": cfg.fps, "quality": cfg.quality, **dict(cfg.reader_options)}

    def _generate_examples(
        self, items: list[str], root: str, split: str
    ) -> Iterator[tuple[str, dict[str, Any]]]:
        read: Callable[..., list[Clip]] = sources.get_source(self.SOURCE).read_item
        opts = self._read_options()
        errors: list[MotionDataError] = []
        good = 0
        for item in items:
            try:
                clips = read(item, root=root, **opts)
            except MotionDataError as e:
                err = e.with_path(item)
                log.warning("%s: skipping bad file in split %r: %s", self.name, split, err)
                errors.append(err)
                self.info.metadata["bad_files"].append(
                    {"split": split, "path": err.path, "error": str(err)}
                )
                continue
            good += 1
            for clip in clips:
                clip = file_splits.with_split(clip, split)
                yield clip.source_id, clip_to_example(clip)
        if not items:
            raise MotionDataError(f"no {self.SOURCE} files found for split {split!r}", path=root)
        if good == 0:  # TFDS cannot write an empty split
            listing = "\n  ".join(str(e) for e in errors)
            raise MotionDataError(
                f"none of the {len(items)} files of split {split!r} could be read (fix or "
                f"remove them):\n  {listing}",
                path=root,
            )


class HumanML3DJoints(_FileMotionBuilder):
    """HumanML3D joint positions with captions (sub-span captions become cropped clips)."""

    name = "humanml3d_joints"  # TFDS would derive "human_m_l3_d_joints" from the class name
    SOURCE = "humanml3d"
    DESCRIPTION = (
        "HumanML3D new_joints as 15-joint positions (metres, z up) with their captions; "
        "sub-span captions are cropped clips named <name>#<start>-<end>."
    )
    MANUAL_DOWNLOAD_INSTRUCTIONS = """
    Put the HumanML3D folder (made by HumanML3D's motion_representation.ipynb) in the manual
    dir, or point manual_dir at it: it must hold new_joints/<name>.npy and texts/<name>.txt
    (a HumanML3D/ subfolder is also found). train.txt / val.txt / test.txt, when present,
    define the splits.
    """

    def _root(self, dl_manager: tfds.download.DownloadManager) -> str:
        return humanml3d.find_root(super()._root(dl_manager))

    def _split_items(self, root: str) -> dict[str, list[str]]:
        splits = humanml3d.available_splits(root)
        if not splits:  # a motion's clips are named after it (crops: <name>#<start>-<end>)
            return self._hashed(
                humanml3d.list_items(root), lambda p: os.path.basename(p).removesuffix(".npy")
            )
        return {s: humanml3d.list_items(root, split=s) for s in splits}


class AmassJoints(_FileMotionBuilder):
    """AMASS-style .npz joint positions (any folder tree of .npz files)."""

    SOURCE = "amass"
    DESCRIPTION = "AMASS-style joint positions (.npz) as 15-joint positions (metres, z up)."
    MANUAL_DOWNLOAD_INSTRUCTIONS = """
    Put .npz files of joint positions (keys joints/positions/joint_positions [T, J, 3] and
    mocap_framerate/fps) anywhere under the manual dir; subfolders are searched.
    """


class BvhMotion(_FileMotionBuilder):
    """BVH motion capture files (any folder tree of .bvh files)."""

    SOURCE = "bvh"
    DESCRIPTION = "BVH motion capture as 15-joint positions (metres, z up)."
    MANUAL_DOWNLOAD_INSTRUCTIONS = """
    Put .bvh files anywhere under the manual dir; subfolders are searched. Units are
    guessed from the skeleton size unless reader_options={"scale": ...} is given.
    """


class SyntheticMotion(_LocalModuleBuilder):
    """Procedurally generated clips from data_pipelines.synthetic.generate_clips, in the
    train / val / test splits of their ``split_random``."""

    VERSION = tfds.core.Version("1.1.0")
    RELEASE_NOTES = {
        "1.0.0": "Initial release (every clip in train).",
        "1.1.0": "Splits train / val / test follow each clip's split_random.",
    }
    BUILDER_CONFIGS = [make_synthetic_config(256, 0)]

    def __init__(
        self,
        *,
        num_clips: int | None = None,
        seed: int | None = None,
        fps: float | None = None,
        config: str | tfds.core.BuilderConfig | None = None,
        **kwargs: Any,
    ):
        if any(v is not None for v in (num_clips, seed, fps)):
            if config is not None:
                raise ValueError("pass either config= or num_clips/seed/fps, not both")
            default = self.BUILDER_CONFIGS[0]
            config = make_synthetic_config(
                default.num_clips if num_clips is None else num_clips,
                default.seed if seed is None else seed,
                default.fps if fps is None else fps,
            )
            config = _registered(self.BUILDER_CONFIGS, config)
        kwargs.setdefault("file_format", FILE_FORMAT)
        super().__init__(config=config, **kwargs)

    def _info(self) -> tfds.core.DatasetInfo:
        return tfds.core.DatasetInfo(
            builder=self,
            description="Synthetic 15-joint motion clips (quality 'synthetic').",
            features=motion_features(),
            homepage=None,
        )

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        del dl_manager  # nothing to download or read
        if generate_clips is None:
            raise ImportError(
                f"SyntheticMotion needs data_pipelines.synthetic.generate_clips: "
                f"{_SYNTHETIC_IMPORT_ERROR}"
            )
        cfg: SyntheticConfig = self.builder_config
        by_split: dict[str, list[int]] = {}
        for i in range(cfg.num_clips):  # split_random is a hash of (seed, index): no clip needed
            by_split.setdefault(synthetic_splits.split_random(cfg.seed, i), []).append(i)
        order = [name for name, _ in synthetic_splits.RANDOM_FRACTIONS]
        return {s: self._generate_examples(by_split[s], s) for s in order if s in by_split}

    def _generate_examples(
        self, indices: list[int], split: str
    ) -> Iterator[tuple[str, dict[str, Any]]]:
        cfg: SyntheticConfig = self.builder_config
        for i in indices:
            clip = generate_clip(i, cfg.seed, cfg.fps)  # the clip generate_clips gives at i
            if clip.meta_dict.get("split_random") != split:  # pragma: no cover - a safety net
                raise AssertionError(f"clip {i}: split_random is not {split!r}")
            # Index prefix: unique keys even if the generator repeats a source_id.
            yield f"{i:08d}/{clip.source_id}", clip_to_example(clip)


# --------------------------------------------------------------------------------------------
# Entry points for the CLI

BUILDERS: dict[str, type[tfds.core.GeneratorBasedBuilder]] = {
    "humanml3d": HumanML3DJoints,
    "amass": AmassJoints,
    "bvh": BvhMotion,
    "synthetic": SyntheticMotion,
}


def make_builder(
    source: str,
    *,
    data_dir: str | os.PathLike,
    manual_dir: str | os.PathLike | None = None,
    fps: float = sources.DEFAULT_FPS,
    num_clips: int | None = None,
    seed: int | None = None,
    quality: str | None = None,
    reader_options: dict[str, Any] | None = None,
) -> tfds.core.GeneratorBasedBuilder:
    """The builder for ``source`` ("humanml3d" | "amass" | "bvh" | "synthetic").

    File sources read ``manual_dir``; "synthetic" uses ``num_clips``/``seed`` (defaults of
    its default config where None). Call ``download_and_prepare(download_config=
    download_config(manual_dir))`` next.
    """
    if source not in BUILDERS:
        raise ValueError(f"unknown TFDS source {source!r}; expected one of {', '.join(BUILDERS)}")
    data_dir = os.fspath(data_dir)
    if source == "synthetic":
        return SyntheticMotion(num_clips=num_clips, seed=seed, fps=fps, data_dir=data_dir)
    return BUILDERS[source](
        fps=fps,
        quality=quality,
        reader_options=reader_options,
        manual_dir=manual_dir,
        data_dir=data_dir,
    )


def download_config(manual_dir: str | os.PathLike | None = None) -> tfds.download.DownloadConfig:
    """A DownloadConfig reading the local copy in ``manual_dir`` (no network is used)."""
    return tfds.download.DownloadConfig(
        manual_dir=None if manual_dir is None else os.fspath(manual_dir)
    )
