"""Recording files: round trips, every contract violation's message, damaged and partial files."""

from __future__ import annotations

import errno
import json
import os
import pickle
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import LeavesAMark
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from recording_cases import NAMES, VARIANTS, H, T, W, broken_recordings, good_arrays, write_raw

from tracker.io.recording import (
    JOINT_NAMES,
    Intrinsics,
    Recording,
    RecordingError,
    gt_in_vocabulary,
    load_recording,
    save_recording,
)


def save_good(path: Path) -> dict[str, Any]:
    a = good_arrays()
    save_recording(
        path, a["depth"], a["intrinsics"], a["timestamps"], json.loads(str(a["meta"])),
        amplitude=a["amplitude"], gt_joints=a["gt_joints"], gt_joint_names=list(NAMES),
    )  # fmt: skip
    return a


def test_round_trip_keeps_every_array(tmp_path: Path) -> None:
    path = tmp_path / "take.npz"
    a = save_good(path)
    rec = load_recording(path)
    assert len(rec) == T
    for key in ("depth", "timestamps", "amplitude", "gt_joints"):
        got = getattr(rec, key)
        assert got.dtype == a[key].dtype and np.array_equal(got, a[key])
        assert not got.flags.writeable
    assert rec.intrinsics == Intrinsics(10.0, 11.0, 3.5, 2.5, W, H)
    assert rec.meta == {"sensor": "SR4000", "fps": 30, "source": "test"}
    assert rec.gt_joint_names == NAMES
    assert rec.fps == 30.0 and rec.duration == pytest.approx(3 / 30)
    # The file itself holds exactly the contract's dtypes.
    with np.load(path, allow_pickle=False) as raw:
        assert raw["intrinsics"].dtype == np.float64 and raw["meta"].shape == ()
        assert raw["gt_joint_names"].dtype.kind == "U"


def test_frames_are_in_metres_with_vocabulary_ground_truth(tmp_path: Path) -> None:
    path = tmp_path / "take.npz"
    a = save_good(path)
    rec = load_recording(path)
    frames = list(rec)
    assert [f.index for f in frames] == list(range(T))
    frame = rec.frame(-1)
    assert frame.index == T - 1 and frame.time == pytest.approx((T - 1) / 30)
    assert frame.depth.dtype == np.float32
    assert np.allclose(frame.depth, a["depth"][-1] / 1000.0)
    assert frame.gt_joints is not None and frame.gt_joints.shape == (16, 3)
    assert not frame.gt_joints.flags.writeable
    assert np.array_equal(frame.gt_joints[JOINT_NAMES.index("head")], a["gt_joints"][-1, 1])
    vocab = gt_in_vocabulary(rec)
    assert vocab.shape == (T, 16, 3) and vocab.dtype == np.float32
    missing = [j for j, name in enumerate(JOINT_NAMES) if name not in NAMES]
    assert np.isnan(vocab[:, missing]).all()
    assert np.array_equal(vocab[:, JOINT_NAMES.index("pelvis")], a["gt_joints"][:, 0])
    with pytest.raises(IndexError):
        rec.frame(T)


def test_minimal_recording_and_fps_from_timestamps(tmp_path: Path) -> None:
    path = tmp_path / "bare.npz"
    save_recording(
        path, np.zeros((3, H, W), np.uint16), Intrinsics(10, 10, 4, 3, W, H), [0.0, 0.05, 0.1],
        {"sensor": "x", "fps": None, "source": "y"},
    )  # fmt: skip
    rec = load_recording(path)
    assert rec.amplitude is None and rec.gt_joints is None and rec.frame(0).gt_joints is None
    assert rec.fps == pytest.approx(20.0)
    assert np.isnan(gt_in_vocabulary(rec)).all()


def test_intrinsics_project_inverts_backproject_and_scale_like_resize() -> None:
    k = Intrinsics.from_fov(176, 144, 43.6, 34.6)
    depth = np.random.default_rng(0).uniform(0.5, 5, (144, 176)).astype(np.float32)
    points = k.backproject(depth)
    assert points.shape == (144, 176, 3)
    u, v = np.meshgrid(np.arange(176), np.arange(144))
    assert np.allclose(k.project(points), np.stack([u, v], axis=-1), atol=1e-3)
    half = k.scaled(0.5)
    assert (half.width, half.height) == (88, 72)
    # A 2x2 block's centre at full resolution is its pixel's centre at half resolution.
    assert np.allclose(half.project(points), (k.project(points) + 0.5) * 0.5 - 0.5, atol=1e-3)
    assert np.all(np.isnan(k.project(np.array([0.0, 0.0, 0.0]))))


# Every invalid variant of one part of a file, the rest of the file good.
BAD_FILES = {
    f"{part}: {what}": (changes, word)
    for part, variants in VARIANTS.items()
    for what, changes, word in variants
    if word is not None
}


@pytest.mark.parametrize("case", BAD_FILES)
def test_malformed_file_gives_one_clear_sentence(tmp_path: Path, case: str) -> None:
    changes, word = BAD_FILES[case]
    path = write_raw(tmp_path / "bad.npz", **changes)
    with pytest.raises(RecordingError) as info:
        load_recording(path)
    message = str(info.value)
    assert word in message and case.split(":")[0] in message
    assert str(path) in message and "\n" not in message and message.endswith(".")


@settings(max_examples=150, deadline=None)
@given(case=broken_recordings())
def test_every_mix_of_good_and_bad_parts_is_loaded_or_named(case: tuple[dict[str, Any], str | None]) -> None:
    changes, word = case
    with tempfile.TemporaryDirectory() as folder:
        path = write_raw(Path(folder) / "mixed.npz", **changes)
        if word is None:
            rec = load_recording(path)
            assert len(rec) == T and rec.depth.dtype == np.uint16 and rec.intrinsics.width == W
            return
        with pytest.raises(RecordingError) as info:
            load_recording(path)
    message = str(info.value)
    assert word in message and "\n" not in message and message.endswith(".")


def test_single_frame_and_extra_keys_load(tmp_path: Path) -> None:
    mark = tmp_path / "unpickled"
    path = write_raw(
        tmp_path / "one.npz", depth=good_arrays()["depth"][:1], timestamps=np.array([0.0]),
        amplitude=None, gt_joints=None, gt_joint_names=None,
        notes=np.array("calibrated 2024"), evil=np.array([LeavesAMark(mark)], dtype=object),
    )  # fmt: skip
    rec = load_recording(path)
    assert len(rec) == 1 and rec.duration == 0.0 and rec.fps == 30.0
    assert not mark.exists()  # an extra key is never read, so never unpickled


@pytest.mark.parametrize("shape", [(10**13, 1, 1), (1000, 1000, 1000)])
def test_a_header_claiming_more_data_than_the_file_holds_is_damaged(tmp_path: Path, shape) -> None:
    path = tmp_path / "forged.npz"
    with zipfile.ZipFile(path, "w") as zf:
        for key, value in good_arrays().items():
            with zf.open(f"{key}.npy", "w") as member:
                if key == "depth":
                    header = {"descr": "<u2", "fortran_order": False, "shape": shape}
                    np.lib.format.write_array_header_1_0(member, header)
                    member.write(bytes(100))
                else:
                    np.lib.format.write_array(member, value)
    with pytest.raises(RecordingError, match="damaged or truncated"):
        load_recording(path)


def test_missing_file_folder_and_foreign_files(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="does not exist"):
        load_recording(tmp_path / "nope.npz")
    with pytest.raises(RecordingError, match="folder"):
        load_recording(tmp_path)
    text = tmp_path / "notes.npz"
    text.write_text("hello, not a zip")
    with pytest.raises(RecordingError, match="not an .npz"):
        load_recording(text)
    single = tmp_path / "depth.npy"
    np.save(single, np.zeros(3))
    with pytest.raises(RecordingError, match="single .npy"):
        load_recording(single)


def test_pickled_arrays_are_refused_without_unpickling(tmp_path: Path) -> None:
    mark = tmp_path / "unpickled"
    path = write_raw(tmp_path / "evil.npz", meta=np.array([LeavesAMark(mark)], dtype=object))
    assert b"touch" in pickle.dumps(LeavesAMark(mark))  # the payload really would run
    with pytest.raises(RecordingError, match="pickle") as info:
        load_recording(path)
    assert "'meta'" in str(info.value)
    assert not mark.exists()


def test_truncated_file_is_reported_as_damaged(tmp_path: Path) -> None:
    path = tmp_path / "take.npz"
    save_good(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match="damaged or truncated"):
        load_recording(path)


@pytest.fixture(scope="module")
def good_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("fuzz") / "take.npz"
    save_good(path)
    return path.read_bytes()


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_corrupted_bytes_give_a_recording_or_a_recording_error(
    good_bytes: bytes, data: Any
) -> None:
    blob = bytearray(good_bytes)
    for _ in range(data.draw(st.integers(1, 8), label="flips")):
        position = data.draw(st.integers(0, len(blob) - 1), label="position")
        blob[position] = data.draw(st.integers(0, 255), label="byte")
    blob = blob[: data.draw(st.integers(0, len(blob)), label="length")]
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzzed.npz"
        path.write_bytes(bytes(blob))
        try:
            rec = load_recording(path)
        except RecordingError as exc:
            assert "\n" not in str(exc)
        else:
            assert isinstance(rec, Recording) and len(rec) == T


def test_save_refuses_what_load_would_refuse(tmp_path: Path) -> None:
    a = good_arrays()
    meta = {"sensor": "a", "fps": 30, "source": "b"}
    path = tmp_path / "out.npz"
    with pytest.raises(RecordingError, match="uint16"):
        save_recording(path, a["depth"] / 1000.0, a["intrinsics"], a["timestamps"], meta)
    with pytest.raises(RecordingError, match="strictly increasing"):
        save_recording(path, a["depth"], a["intrinsics"], a["timestamps"][::-1], meta)
    with pytest.raises(RecordingError, match="source"):
        save_recording(
            path, a["depth"], a["intrinsics"], a["timestamps"], {"sensor": "a", "fps": 1}
        )
    with pytest.raises(RecordingError, match="JSON"):
        save_recording(path, a["depth"], a["intrinsics"], a["timestamps"], {**meta, "x": object()})
    with pytest.raises(RecordingError, match="unknown joint"):
        save_recording(
            path, a["depth"], a["intrinsics"], a["timestamps"], meta,
            gt_joints=a["gt_joints"], gt_joint_names=["head", "neck", "tail"],
        )  # fmt: skip
    with pytest.raises(RecordingError, match="folder"):
        save_recording(
            tmp_path / "missing" / "out.npz", a["depth"], a["intrinsics"], a["timestamps"], meta
        )
    assert list(tmp_path.iterdir()) == []


def test_failed_save_leaves_no_partial_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "take.npz"
    save_good(path)
    before = path.read_bytes()

    def disk_full(file: Any, array: Any, **kwargs: Any) -> None:
        file.write(b"half an array")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np.lib.format, "write_array", disk_full)
    with pytest.raises(RecordingError, match="free space"):
        save_good(path)
    with pytest.raises(RecordingError):
        save_good(tmp_path / "new.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.npz"]
    assert path.read_bytes() == before

    def interrupted(file: Any, array: Any, **kwargs: Any) -> None:
        file.write(b"PK\x03\x04")
        raise KeyboardInterrupt

    monkeypatch.setattr(np.lib.format, "write_array", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_good(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.npz"]
    assert path.read_bytes() == before
