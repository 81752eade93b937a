"""Host-side tools for device calls (experiments/slim_playground_wheel.py)."""

from __future__ import annotations

import base64
import hashlib
import zipfile

from experiments import slim_playground_wheel as slim


def _digest(data: bytes) -> str:
    return "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()


def _wheel(path, files: dict[str, bytes]) -> None:
    record = "playground-0.2.0.dist-info/RECORD"
    rows = [f"{n},{_digest(d)},{len(d)}" for n, d in files.items()] + [f"{record},,"]
    with zipfile.ZipFile(path, "w") as z:
        for n, d in files.items():
            z.writestr(n, d)
        z.writestr(record, "\n".join(rows) + "\n")


def test_slim_wheel_drops_other_robots_textures_and_keeps_a_consistent_record(tmp_path):
    wheels = tmp_path / "whl"
    wheels.mkdir()
    keep = tmp_path / "orig"
    loco = "mujoco_playground/_src/locomotion"
    files = {
        f"{loco}/g1/xmls/assets/rocky_texture.png": b"g1" * 100,
        f"{loco}/go1/xmls/assets/rocky_texture.png": b"go1" * 100,
        f"{loco}/t1/xmls/assets/rocky_texture.png": b"t1" * 100,
        f"{loco}/go1/joystick.py": b"print('go1')\n",
        "mujoco_playground/__init__.py": b"",
    }
    path = wheels / "playground-0.2.0-py3-none-any.whl"
    _wheel(path, files)
    assert slim.main(["--wheels", str(wheels), "--keep", str(keep)]) == 0
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        record = z.read("playground-0.2.0.dist-info/RECORD").decode()
    assert f"{loco}/g1/xmls/assets/rocky_texture.png" in names  # the G1's own is kept
    assert f"{loco}/go1/xmls/assets/rocky_texture.png" not in names
    assert f"{loco}/t1/xmls/assets/rocky_texture.png" not in names
    assert f"{loco}/go1/joystick.py" in names  # every module stays importable
    assert "go1/xmls/assets/rocky_texture.png" not in record and "g1/xmls" in record
    slim._check(str(path))  # what the RECORD lists is there, with its hash
    # the original is kept outside the wheel folder, and a second run starts from it
    assert (keep / path.name).exists() and not list(wheels.glob("*.orig"))
    assert slim.main(["--wheels", str(wheels), "--keep", str(keep)]) == 0
    with zipfile.ZipFile(path) as z:
        assert set(z.namelist()) == names
    # a wheel fetched again (whole) replaces the kept original
    files["mujoco_playground/new.py"] = b"x = 1\n"
    _wheel(path, files)
    assert slim.main(["--wheels", str(wheels), "--keep", str(keep)]) == 0
    with zipfile.ZipFile(keep / path.name) as z:
        assert "mujoco_playground/new.py" in z.namelist()
    with zipfile.ZipFile(path) as z:
        assert "mujoco_playground/new.py" in z.namelist()
        assert f"{loco}/go1/xmls/assets/rocky_texture.png" not in z.namelist()


def test_slim_wheel_names_a_folder_without_the_wheel(tmp_path, capsys):
    assert slim.main(["--wheels", str(tmp_path)]) == 2
    assert str(tmp_path) in capsys.readouterr().err
