"""BVH parser, forward kinematics (checked against scipy), units, axes and bad files."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data_pipelines import bvh
from data_pipelines.sources import Y_UP_TO_Z_UP
from hvla_jax import skeleton
from hvla_jax.errors import MotionDataError

ORDERS = ("xyz", "xzy", "yxz", "yzx", "zxy", "zyx")

# A 15-joint rig with the SIMPLE_BVH names, y up, in centimetres (about 170 tall with End
# Sites). (name, parent name, offset)
RIG = (
    ("Hips", None, (0.0, 95.0, 0.0)),
    ("LeftUpLeg", "Hips", (9.0, -5.0, 0.0)),
    ("LeftLeg", "LeftUpLeg", (1.0, -40.0, 2.0)),
    ("LeftFoot", "LeftLeg", (0.0, -42.0, -2.0)),
    ("RightUpLeg", "Hips", (-9.0, -5.0, 0.0)),
    ("RightLeg", "RightUpLeg", (-1.0, -40.0, 2.0)),
    ("RightFoot", "RightLeg", (0.0, -42.0, -2.0)),
    ("Spine", "Hips", (0.0, 35.0, 0.0)),
    ("Head", "Spine", (0.0, 32.0, 1.0)),
    ("LeftArm", "Spine", (18.0, 12.0, 0.0)),
    ("LeftForeArm", "LeftArm", (28.0, 0.0, 0.0)),
    ("LeftHand", "LeftForeArm", (26.0, 0.0, 1.0)),
    ("RightArm", "Spine", (-18.0, 12.0, 0.0)),
    ("RightForeArm", "RightArm", (-28.0, 0.0, 0.0)),
    ("RightHand", "RightForeArm", (-26.0, 0.0, 1.0)),
)
END_SITES = {"LeftFoot": (0, -8, 10), "RightFoot": (0, -8, 10), "Head": (0, 10, 0)}


def channel_names(order: str) -> list[str]:
    return [f"{a.upper()}rotation" for a in order]


def write_bvh(
    path,
    rig,
    motion: np.ndarray,
    *,
    orders: dict[str, str] | None = None,
    root_positions: bool = True,
    frame_time: float = 0.05,
    end_sites: dict | None = None,
    prefix: str = "",
) -> str:
    """Write a BVH of ``rig`` with motion [F, C] (root position first when present, then 3
    rotation values per joint in that joint's order); returns the path as str."""
    orders = orders or {}
    end_sites = END_SITES if end_sites is None else end_sites
    children: dict[str | None, list] = {}
    for name, parent, off in rig:
        children.setdefault(parent, []).append((name, off))
    lines = ["HIERARCHY"]

    def emit(name, off, depth, is_root):
        ind = "  " * depth
        lines.append(f"{ind}{'ROOT' if is_root else 'JOINT'} {prefix}{name}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        chans = channel_names(orders.get(name, "zxy"))
        if is_root and root_positions:
            chans = ["Xposition", "Yposition", "Zposition", *chans]
        lines.append(f"{ind}  CHANNELS {len(chans)} {' '.join(chans)}")
        for child, coff in children.get(name, []):
            emit(child, coff, depth + 1, False)
        if name in end_sites:
            e = end_sites[name]
            lines.extend(
                [f"{ind}  End Site", f"{ind}  {{", f"{ind}    OFFSET {e[0]} {e[1]} {e[2]}"]
            )
            lines.append(f"{ind}  }}")
        lines.append(f"{ind}}}")

    (root_name, _, root_off) = rig[0]
    emit(root_name, root_off, 0, True)
    lines += ["MOTION", f"Frames: {len(motion)}", f"Frame Time: {frame_time:.8f}"]
    lines += [" ".join(f"{v:.8f}" for v in row) for row in motion]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def reference_fk(rig, motion, orders, root_positions=True) -> np.ndarray:
    """Positions [F, J, 3] by scipy rotations, one joint at a time, in file order."""
    names = [r[0] for r in rig]
    out = np.zeros((len(motion), len(rig), 3))
    col = 3 if root_positions else 0
    glob: dict[str, list[Rotation]] = {}
    for j, (name, parent, off) in enumerate(rig):
        order = orders.get(name, "zxy")
        local = [Rotation.from_euler(order.upper(), m[col : col + 3], degrees=True) for m in motion]
        col += 3
        if parent is None:
            base = motion[:, :3] if root_positions else np.broadcast_to(off, (len(motion), 3))
            out[:, j] = base
            glob[name] = local
        else:
            p = names.index(parent)
            out[:, j] = out[:, p] + np.stack([g.apply(off) for g in glob[parent]])
            glob[name] = [g * r for g, r in zip(glob[parent], local, strict=True)]
    return out


def random_motion(rng, num_frames, num_joints, root_positions=True, scale=30.0) -> np.ndarray:
    rot = rng.uniform(-scale, scale, (num_frames, num_joints * 3))
    if not root_positions:
        return rot
    pos = np.array([0.0, 95.0, 0.0]) + rng.normal(0, 10, (num_frames, 3))
    return np.concatenate([pos, rot], axis=1)


CHAIN = (("Hips", None, (0.0, 0.0, 0.0)), ("A", "Hips", (0.0, 10.0, 0.0)), ("B", "A", (5, 0, 0)))


def test_fk_quarter_turn_by_hand(tmp_path):
    # Root turned 90 degrees about z: the child offset (0, 10, 0) goes to (-10, 0, 0); the
    # grandchild offset (5, 0, 0), turned by both the root and A's 90 degrees about x, stays
    # along the root's turned x axis: (0, 5, 0) from A.
    motion = np.array([[1.0, 2.0, 3.0, 90.0, 0, 0, 0, 90.0, 0, 0, 0, 0]])  # zxy order
    path = write_bvh(tmp_path / "c.bvh", CHAIN, motion, end_sites={})
    pos = bvh.forward_kinematics(bvh.parse_bvh(path))
    np.testing.assert_allclose(pos[0, 0], [1, 2, 3], atol=1e-9)
    np.testing.assert_allclose(pos[0, 1], [1 - 10, 2, 3], atol=1e-9)
    np.testing.assert_allclose(pos[0, 2], [1 - 10, 2 + 5, 3], atol=1e-9)


@pytest.mark.parametrize("order", ORDERS)
def test_fk_matches_scipy_in_every_euler_order(tmp_path, order):
    rng = np.random.default_rng(ORDERS.index(order))
    others = ORDERS[(ORDERS.index(order) + 1) % 6]  # a different order on the children
    orders = {"Hips": order, "A": others, "B": order}
    motion = random_motion(rng, 5, 3, scale=120.0)
    path = write_bvh(tmp_path / "c.bvh", CHAIN, motion, orders=orders, end_sites={})
    got = bvh.forward_kinematics(bvh.parse_bvh(path))
    np.testing.assert_allclose(got, reference_fk(CHAIN, motion, orders), atol=1e-6)


def test_position_channels_replace_the_offset_on_any_joint(tmp_path):
    text = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 3 Zrotation Xrotation Yrotation
  JOINT A
  {
    OFFSET 0 10 0
    CHANNELS 6 Yposition Xposition Zposition Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 1 0 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.05
0 0 0 7 3 4 0 0 0
"""
    p = tmp_path / "p.bvh"
    p.write_text(text)
    pos = bvh.forward_kinematics(bvh.parse_bvh(str(p)))
    # Channels are (y, x, z) = (7, 3, 4): A sits at (3, 7, 4), not at its OFFSET.
    np.testing.assert_allclose(pos[0, 1], [3, 7, 4])
    np.testing.assert_allclose(pos[0, 2], [4, 7, 4])


def test_read_bvh_round_trip_cm_y_up(tmp_path):
    rng = np.random.default_rng(0)
    orders = {name: ORDERS[i % 6] for i, (name, _, _) in enumerate(RIG)}
    motion = random_motion(rng, 7, len(RIG))
    path = write_bvh(tmp_path / "walk.bvh", RIG, motion, orders=orders, frame_time=0.05)
    clip = bvh.read_bvh(path, fps=20.0, root=str(tmp_path))
    ref = reference_fk(RIG, motion, orders)  # already in our joint order
    expected = 0.01 * ref @ Y_UP_TO_Z_UP.T
    np.testing.assert_allclose(clip.joints, expected, atol=1e-5)
    assert clip.joints.shape == (7, 15, 3) and clip.joints.dtype == np.float32
    assert clip.fps == 20.0 and clip.source_id == "walk.bvh" and clip.quality == "mocap"
    meta = clip.meta_dict
    assert meta["unit"] == "cm" and meta["skeleton_map"] == "simple_bvh"
    # z up: the head is above the feet; metres: a body about 1.6 m tall.
    assert 1.3 < clip.joints[0, skeleton.HEAD, 2] - clip.joints[0, skeleton.LEFT_FOOT, 2] < 2.2


def test_read_bvh_z_up_explicit_scale_and_namespace(tmp_path):
    rng = np.random.default_rng(1)
    motion = random_motion(rng, 4, len(RIG))
    path = write_bvh(tmp_path / "m.bvh", RIG, motion, prefix="mixamorig:", frame_time=0.05)
    clip = bvh.read_bvh(path, up_axis="z", scale=0.5, quality="video")
    np.testing.assert_allclose(clip.joints, 0.5 * reference_fk(RIG, motion, {}), atol=1e-5)
    assert clip.quality == "video" and clip.meta_dict["unit"] == "custom"


def test_read_bvh_resamples_120_to_20_fps(tmp_path):
    rng = np.random.default_rng(2)
    motion = random_motion(rng, 13, len(RIG), scale=5.0)
    # 0.008333 s is how exporters print 1/120 s: read as exactly 120 fps.
    path = write_bvh(tmp_path / "f.bvh", RIG, motion, frame_time=0.008333)
    clip = bvh.read_bvh(path, fps=20.0)
    assert clip.num_frames == 3 and clip.meta_dict["source_fps"] == 120.0
    ref = 0.01 * reference_fk(RIG, motion, {}) @ Y_UP_TO_Z_UP.T
    np.testing.assert_allclose(clip.joints, ref[::6], atol=1e-5)


@pytest.mark.parametrize(
    "size_scale, unit",
    [(0.01, "m"), (0.1773, "cmu"), (1.0, "cm"), (10.0, "mm")],
)
def test_auto_scale_bands(tmp_path, size_scale, unit):
    rig = tuple((n, p, tuple(size_scale * np.array(o))) for n, p, o in RIG)
    ends = {k: tuple(size_scale * np.array(v)) for k, v in END_SITES.items()}
    motion = np.zeros((2, 3 + 3 * len(RIG)))
    motion[:, :3] = rig[0][2]
    path = write_bvh(tmp_path / "u.bvh", rig, motion, end_sites=ends)
    clip = bvh.read_bvh(path)
    assert clip.meta_dict["unit"] == unit
    height = clip.joints[0, :, 2].max() - clip.joints[0, :, 2].min()
    assert 1.2 < height < 2.0  # every band lands near a human height


def test_explicit_skeleton_map_and_read_item(tmp_path):
    renamed = tuple((f"j_{n}", p and f"j_{p}", o) for n, p, o in RIG)
    motion = random_motion(np.random.default_rng(3), 3, len(RIG))
    path = write_bvh(tmp_path / "r.bvh", renamed, motion, end_sites={}, frame_time=0.05)
    with pytest.raises(MotionDataError, match="missing") as e:
        bvh.read_bvh(path)
    assert path in str(e.value)
    smap = skeleton.SkeletonMap("j", {k: f"j_{v}" for k, v in skeleton.SIMPLE_BVH.joints.items()})
    clips = bvh.read_item(path, skeleton_map=smap, scale="cm")
    assert len(clips) == 1 and clips[0].meta_dict["skeleton_map"] == "j"
    ref = 0.01 * reference_fk(renamed, motion, {}) @ Y_UP_TO_Z_UP.T
    np.testing.assert_allclose(clips[0].joints, ref, atol=1e-5)


def test_list_items_and_iter_bvh(tmp_path):
    motion = random_motion(np.random.default_rng(4), 3, len(RIG))
    (tmp_path / "b").mkdir()
    write_bvh(tmp_path / "b" / "2.bvh", RIG, motion)
    write_bvh(tmp_path / "a.BVH", RIG, motion)
    (tmp_path / "notes.txt").write_text("x")
    items = bvh.list_items(tmp_path)
    assert [i[len(str(tmp_path)) + 1 :] for i in items] == ["a.BVH", "b/2.bvh"]
    assert [c.source_id for c in bvh.iter_bvh(tmp_path)] == ["a.BVH", "b/2.bvh"]
    (tmp_path / "c.bvh").write_text("HIERARCHY\n")
    with pytest.raises(MotionDataError, match="c.bvh"):
        list(bvh.iter_bvh(tmp_path))


# --------------------------------------------------------------------------------------------
# Bad files: each raises MotionDataError naming the file (and the line where it applies)


@pytest.fixture
def good_text(tmp_path) -> str:
    motion = random_motion(np.random.default_rng(5), 3, len(RIG), scale=10.0)
    path = write_bvh(tmp_path / "good.bvh", RIG, motion)
    bvh.read_bvh(path)  # the unbroken file reads
    return (tmp_path / "good.bvh").read_text()


def _motion_start(lines: list[str]) -> int:
    return lines.index("MOTION")


def _bad(tmp_path, text: str, match: str):
    p = tmp_path / "bad.bvh"
    p.write_text(text)
    with pytest.raises(MotionDataError, match=match) as e:
        bvh.read_bvh(str(p))
    assert str(p) in str(e.value) and e.value.path == str(p)
    return e.value


def test_truncated_frames(tmp_path, good_text):
    text = "\n".join(good_text.splitlines()[:-1]) + "\n"
    _bad(tmp_path, text, "truncated: 'Frames: 3' but only 2 frame lines")


def test_truncated_mid_line(tmp_path, good_text):
    lines = good_text.splitlines()
    n = len(lines)
    lines[-1] = " ".join(lines[-1].split()[:10])
    _bad(tmp_path, "\n".join(lines), f"line {n}: expected 48 values")


def test_truncated_hierarchy(tmp_path, good_text):
    lines = good_text.splitlines()
    _bad(tmp_path, "\n".join(lines[:20]), "HIERARCHY ends")


def test_missing_motion_section(tmp_path, good_text):
    lines = good_text.splitlines()
    _bad(tmp_path, "\n".join(lines[: _motion_start(lines)]), "missing MOTION")


def test_bad_number_in_motion_and_offset(tmp_path, good_text):
    lines = good_text.splitlines()
    m = _motion_start(lines)
    bad = list(lines)
    bad[m + 4] = bad[m + 4].replace(bad[m + 4].split()[5], "1.2.3", 1)
    _bad(tmp_path, "\n".join(bad), f"line {m + 5}: bad number '1.2.3'")
    bad = list(lines)
    bad[3] = "  OFFSET 0 abc 0"
    _bad(tmp_path, "\n".join(bad), "line 4: bad number 'abc' in the OFFSET of Hips")


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_motion_values(tmp_path, good_text, value):
    lines = good_text.splitlines()
    m = _motion_start(lines)
    row = lines[m + 3].split()
    row[7] = value
    lines[m + 3] = " ".join(row)
    _bad(tmp_path, "\n".join(lines), f"line {m + 4}: non-finite")


@pytest.mark.parametrize(
    "frame_time, match",
    [("0", "positive"), ("-0.033", "positive"), ("nan", "positive"), ("abc", "bad Frame Time")],
)
def test_bad_frame_time(tmp_path, good_text, frame_time, match):
    lines = good_text.splitlines()
    m = _motion_start(lines)
    lines[m + 2] = f"Frame Time: {frame_time}"
    err = _bad(tmp_path, "\n".join(lines), match)
    assert f"line {m + 3}" in str(err)


def test_missing_frame_time(tmp_path, good_text):
    lines = good_text.splitlines()
    m = _motion_start(lines)
    del lines[m + 2]
    _bad(tmp_path, "\n".join(lines), "missing 'Frame Time")


def test_absurd_frame_rate(tmp_path, good_text):
    lines = good_text.splitlines()
    lines[_motion_start(lines) + 2] = "Frame Time: 0.00001"  # 100000 fps
    _bad(tmp_path, "\n".join(lines), "absurd frame rate")


def test_zero_frames(tmp_path, good_text):
    lines = good_text.splitlines()
    m = _motion_start(lines)
    text = "\n".join(lines[: m + 1] + ["Frames: 0", "Frame Time: 0.0333"])
    _bad(tmp_path, text, "zero frames")


def test_one_frame(tmp_path, good_text):
    lines = good_text.splitlines()
    m = _motion_start(lines)
    text = "\n".join(lines[: m + 1] + ["Frames: 1", lines[m + 2], lines[m + 3]])
    _bad(tmp_path, text, "at least 2 frames")


def test_more_frame_lines_than_declared(tmp_path, good_text):
    lines = good_text.splitlines()
    lines[_motion_start(lines) + 1] = "Frames: 2"
    _bad(tmp_path, "\n".join(lines), "more frame lines")


def test_no_map_fits_names_missing_joints(tmp_path, good_text):
    text = good_text.replace("LeftForeArm", "LeftElbowX").replace("RightHand", "RWrist")
    err = _bad(tmp_path, text, "no built-in skeleton map fits")
    assert "LeftForeArm" in str(err) and "RightHand" in str(err)


def test_not_a_bvh(tmp_path):
    _bad(tmp_path, "\x00\x01garbage", "not a BVH file")


def test_bad_channels(tmp_path, good_text):
    _bad(tmp_path, good_text.replace("Zrotation Xrotation Yrotation", "Zrotation Xrot Y", 1),
         "bad channels")  # fmt: skip


def test_tolerated_exporter_variants(tmp_path, good_text):
    # A byte-order mark, CRLF line ends, upper-case channel names and "End site".
    text = good_text.replace("Zrotation", "ZROTATION").replace("End Site", "End site")
    p = tmp_path / "v.bvh"
    p.write_bytes(b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode())
    clip = bvh.read_bvh(str(p))
    ref = bvh.read_bvh(str(tmp_path / "good.bvh"))
    np.testing.assert_array_equal(clip.joints, ref.joints)


@pytest.mark.parametrize(
    "frame_time, fps",
    [("0.0083", 120.0), ("0.0333", 30.0), ("0.033", 30.0), ("0.0167", 60.0),
     ("0.008333", 120.0), ("0.0333667", None),  # NTSC 29.97 fps stays as it is
     ("0.03", None), ("0.011", None)],  # too coarse to tell (29-40 fps; 87-95 fps): literal
)  # fmt: skip
def test_frame_time_printed_short_reads_as_the_integer_rate(tmp_path, good_text, frame_time, fps):
    lines = good_text.splitlines()
    lines[_motion_start(lines) + 2] = f"Frame Time: {frame_time}"
    p = tmp_path / "short.bvh"
    p.write_text("\n".join(lines))
    clip = bvh.read_bvh(str(p), fps=120.0)  # 3 frames: keep them all at any source rate
    expected = fps if fps is not None else 1.0 / float(frame_time)
    assert clip.meta_dict["source_fps"] == pytest.approx(expected, abs=1e-9)
