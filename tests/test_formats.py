"""Dataset readers: synthetic files in each layout converted and read back, and their errors."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker.__main__ import main
from tracker.io.formats import FormatError
from tracker.io.formats.convert import convert
from tracker.io.formats.stanford import EVAL_RECORD, TOF_RECORD, eval_dtype, tof_dtype
from tracker.io.recording import load_recording

# A known pinhole camera per format: (fx, fy, cx, cy), image height and width.
TOF_CAMERA, TOF_H, TOF_W = (221.3, 219.8, 88.4, 71.2), 144, 176
EVAL_CAMERA, EVAL_H, EVAL_W = (285.6, 286.1, 161.2, 118.7), 240, 320


def scene_depth(t: int, h: int, w: int) -> np.ndarray:
    """(H, W) z in metres: a tilted wall with a bump, a few invalid pixels (0)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = 2.5 + 0.004 * u - 0.002 * v + 0.3 * np.exp(-((u - w / 2) ** 2 + (v - h / 2) ** 2) / 300.0)
    z += 0.01 * t
    z[(u + v + t) % 37 == 0] = 0.0
    return z


def scene_points(t: int, camera: tuple[float, ...], h: int, w: int) -> np.ndarray:
    """(H, W, 3) camera-frame points (OpenCV axes, metres); invalid pixels are (0, 0, 0)."""
    fx, fy, cx, cy = camera
    z = scene_depth(t, h, w)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    return np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=-1)


def stored(points: np.ndarray, order: str, unit: float, y_up: bool) -> np.ndarray:
    """Points as a file stores them: flat, in `order` ("rows": row-major image; "cols": its
    transpose, i.e. the other dimension as the row count), in `unit` per metre, y maybe up."""
    p = points * np.array([1.0, -1.0 if y_up else 1.0, 1.0]) * unit
    if order == "cols":
        p = p.transpose(1, 0, 2)
    return p.reshape(-1, 3).astype("<f4")


# Markers of the ToF test: id -> (frame -> position in the contract frame, metres or None).
MARKERS = {
    7: [(0.1, -0.2, 2.4), (0.11, -0.2, 2.41), (0.12, -0.21, 2.42)],
    3: [(-0.3, 0.5, 2.6), None, (-0.31, 0.52, 2.6)],
    12: [None, (0.0, 0.0, 3.0), (0.01, 0.0, 3.0)],
}


def write_tof(path: Path, record: int, order: str, unit: float, y_up: bool, n: int = 3) -> None:
    """A *.cal.bin file packed field by field (independent of the reader's numpy dtype)."""
    blob = bytearray()
    for t in range(n):
        xyz = stored(scene_points(t, TOF_CAMERA, TOF_H, TOF_W), order, unit, y_up)
        amp = (np.arange(TOF_H * TOF_W).reshape(TOF_H, TOF_W) + t) % 60000
        flat_amp = (amp.T if order == "cols" else amp).astype("<u2").ravel()
        blob += struct.pack("<iiq", -1982, 100 + t, 10**12 + 40_000 * t)  # microseconds, 25 fps
        blob += xyz.tobytes() + np.full(TOF_H * TOF_W, 9, "<u2").tobytes() + flat_amp.tobytes()
        blob += np.full(TOF_H * TOF_W, 5, "<u2").tobytes()
        slots = sorted(MARKERS, reverse=bool(t % 2))  # slot order changes from frame to frame
        blob += struct.pack("<i", len(slots))
        for k in range(64):
            if k < len(slots):
                pos = MARKERS[slots[k]][t]
                cond = -1.0 if pos is None else 0.8
                x, y, z = (np.array(pos or (0, 0, 0)) * [1, -1 if y_up else 1, 1] * unit).tolist()
                blob += struct.pack("<iiffffI", slots[k], 100 + t, x, y, z, cond, 1)
            else:
                blob += struct.pack("<iiffffI", 99, 0, 1e3, 1e3, 1e3, 1.0, 0)  # unused slot
        blob += b"\0" * (record - TOF_RECORD)
    path.write_bytes(bytes(blob))


def test_record_layouts_have_the_documented_sizes_and_offsets() -> None:
    tof = tof_dtype()
    assert tof.itemsize == 458_004 and tof_dtype(458_008).itemsize == 458_008
    assert [tof.fields[k][1] for k in ("xyz", "dist", "amp", "conf", "n_markers", "markers")] == [
        16, 304_144, 354_832, 405_520, 456_208, 456_212]
    ev = eval_dtype()
    assert ev.itemsize == EVAL_RECORD == 930_704
    assert [ev.fields[k][1] for k in ("xyz", "markers", "joints", "names", "seen")] == [
        16, 921_616, 922_000, 922_384, 930_576]


@pytest.mark.parametrize(
    "record, order, unit, y_up",
    [(458_004, "rows", 1.0, False), (458_008, "rows", 1000.0, True),
     (458_004, "cols", 1000.0, False), (458_008, "cols", 1.0, True)],
)
def test_tof_file_converts_with_its_camera_depth_amplitude_and_markers(
    tmp_path: Path, record: int, order: str, unit: float, y_up: bool
) -> None:
    src, out = tmp_path / "seq01.cal.bin", tmp_path / "seq01.npz"
    write_tof(src, record, order, unit, y_up)
    assert src.stat().st_size == 3 * record
    meta = convert(src, out)

    rec = load_recording(out)
    assert rec.depth.shape == (3, TOF_H, TOF_W)
    np.testing.assert_allclose(rec.intrinsics.as_array(), TOF_CAMERA, atol=2e-3)
    for t in range(3):
        expected = np.rint(scene_depth(t, TOF_H, TOF_W) * 1000).astype(np.uint16)
        np.testing.assert_array_equal(rec.depth[t], expected)
    amp = (np.arange(TOF_H * TOF_W).reshape(TOF_H, TOF_W) + 2) % 60000
    np.testing.assert_array_equal(rec.amplitude[2], amp)
    np.testing.assert_allclose(rec.timestamps, [0.0, 0.04, 0.08], atol=1e-9)
    assert meta["fps"] == pytest.approx(25.0) and meta["record_bytes"] == record
    assert meta["points_unit"] == ("m" if unit == 1.0 else "mm") and meta["flipped_y"] == y_up
    assert meta["transposed"] == (order == "cols") and not meta["flipped_x"]
    assert rec.gt_joints is None

    with np.load(out, allow_pickle=False) as npz:
        ids, gt = npz["gt_marker_ids"], npz["gt_markers"]
    assert ids.tolist() == [3, 7, 12] and gt.shape == (3, 3, 3) and gt.dtype == np.float32
    for column, marker_id in enumerate(ids):
        for t, pos in enumerate(MARKERS[int(marker_id)]):
            if pos is None:
                assert np.isnan(gt[t, column]).all()
            else:
                np.testing.assert_allclose(gt[t, column], pos, atol=1e-6)


def test_camera_fit_works_on_the_points_in_front_of_the_camera_only(tmp_path: Path) -> None:
    """Invalid pixels stored as (0, 0, 0) do not disturb the fit."""
    src = tmp_path / "a.cal.bin"
    write_tof(src, 458_008, "rows", 1.0, False, n=1)
    rec_path = tmp_path / "a.npz"
    meta = convert(src, rec_path)
    assert meta["pinhole_rms_px"] < 1e-3 and not meta["transposed"]
    assert (load_recording(rec_path).depth[0] == 0).sum() == (scene_depth(0, TOF_H, TOF_W) == 0).sum()


def cli_error(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("error: ")
    return err


def test_damaged_tof_files_give_one_clear_sentence(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = tmp_path / "good.cal.bin"
    write_tof(good, 458_008, "rows", 1.0, False)
    data = good.read_bytes()
    out = str(tmp_path / "x.npz")

    cut = tmp_path / "cut.cal.bin"
    cut.write_bytes(data[: 2 * 458_008 + 1000])
    assert "ends 1,000 bytes into frame 3" in cli_error(["convert", str(cut), "--out", out], capsys)

    short = tmp_path / "short.cal.bin"
    short.write_bytes(data[:300_000])
    assert "shorter than one" in cli_error(["convert", str(short), "--out", out], capsys)

    wrong = tmp_path / "wrong.cal.bin"
    wrong.write_bytes(b"\0" * 8 + data[8:])
    assert "magic number -1982" in cli_error(["convert", str(wrong), "--out", out], capsys)

    third = bytearray(data)
    third[2 * 458_008 : 2 * 458_008 + 4] = b"\0\0\0\0"
    bad = tmp_path / "bad.cal.bin"
    bad.write_bytes(bytes(third))
    assert "frame 3 of 3 lacks the magic number" in cli_error(["convert", str(bad), "--out", out], capsys)

    noise = bytearray(data[:458_008])
    rng = np.random.default_rng(1)
    noise[16:16 + 304_128] = rng.uniform(0.5, 4.0, 76_032).astype("<f4").tobytes()
    garbage = tmp_path / "noise.cal.bin"
    garbage.write_bytes(bytes(noise))
    assert "fit no pinhole camera" in cli_error(["convert", str(garbage), "--out", out], capsys)
    assert not Path(out).exists()


def write_eval(path: Path, order: str, n: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A seq_*.bin file in the assumed EVAL layout (metres, y up); returns markers and joints."""
    rng = np.random.default_rng(3)
    markers = rng.uniform(-1, 1, (n, 32, 3)) + [0, 0, 3]
    joints = rng.uniform(-1, 1, (n, 32, 3)) + [0, 0, 3]
    seen = np.ones((n, 32), np.int32)
    seen[-1, 4] = 0
    up = np.array([1.0, -1.0, 1.0])
    blob = bytearray()
    for t in range(n):
        blob += struct.pack("<iiq", t, 32, 5_000_000 + t * 33_333_333)  # nanoseconds, 30 fps
        blob += stored(scene_points(t, EVAL_CAMERA, EVAL_H, EVAL_W), order, 1.0, True).tobytes()
        blob += (markers[t] * up).astype("<f4").tobytes() + (joints[t] * up).astype("<f4").tobytes()
        blob += b"".join(f"marker{k:02d}".encode().ljust(256, b"\0") for k in range(32))
        blob += seen[t].astype("<i4").tobytes()
    path.write_bytes(bytes(blob))
    markers[seen == 0] = np.nan
    return markers, joints


@pytest.mark.parametrize("order", ["rows", "cols"])
def test_eval_file_converts_with_markers_joints_and_names(tmp_path: Path, order: str) -> None:
    src, out = tmp_path / "seq_05.bin", tmp_path / "seq_05.npz"
    markers, joints = write_eval(src, order)
    meta = convert(src, out)
    rec = load_recording(out)
    assert rec.depth.shape == (2, EVAL_H, EVAL_W) and rec.amplitude is None
    np.testing.assert_allclose(rec.intrinsics.as_array(), EVAL_CAMERA, atol=2e-3)
    np.testing.assert_array_equal(rec.depth[1], np.rint(scene_depth(1, EVAL_H, EVAL_W) * 1000))
    np.testing.assert_allclose(rec.timestamps, [0.0, 1 / 30], atol=1e-6)
    assert meta["format"] == "stanford-eval" and meta["times_from"] == "timestamps in ns"
    with np.load(out, allow_pickle=False) as npz:
        np.testing.assert_allclose(npz["gt_markers"], markers, atol=1e-6)
        np.testing.assert_allclose(npz["gt_eval_joints"], joints, atol=1e-6)
        assert npz["gt_marker_names"][4] == "marker04" and npz["gt_marker_ids"].tolist() == list(range(32))


def test_eval_file_of_the_wrong_size_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "seq_01.bin"
    write_eval(src, "rows", n=1)
    src.write_bytes(src.read_bytes() + b"\0" * 8)
    with pytest.raises(FormatError, match=r"ends 8 bytes into frame 2 \(frames are 930,704 bytes\)"):
        convert(src, tmp_path / "x.npz")


def write_png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def test_png_folder_with_intrinsics_option_and_rate(tmp_path: Path) -> None:
    folder = tmp_path / "frames"
    frames = [np.full((6, 8), 1000 + 10 * i, np.uint16) for i in range(11)]
    frames[3][2, 2] = 0
    for i, image in enumerate(frames):
        write_png(folder / f"depth_{i}.png", image)  # depth_10 sorts after depth_9
    assert main(["convert", str(folder), "--out", str(tmp_path / "f.npz"), "--intrinsics",
                 "500,501,3.5,2.5", "--fps", "15", "--sensor", "RealSense D435"]) == 0
    rec = load_recording(tmp_path / "f.npz")
    np.testing.assert_array_equal(rec.depth, np.stack(frames))
    np.testing.assert_allclose(rec.timestamps, np.arange(11) / 15)
    assert rec.intrinsics.as_array().tolist() == [500, 501, 3.5, 2.5]
    assert rec.meta["sensor"] == "RealSense D435" and rec.fps == 15


def test_tum_folder_uses_depth_txt_times_scale_and_a_json_camera(tmp_path: Path) -> None:
    root = tmp_path / "rgbd_dataset_freiburg1_xyz"
    raw = [np.full((4, 5), 5000 * (i + 1), np.uint16) for i in range(3)]  # 1, 2, 3 m at 5000/m
    stamps = [1305031102.160407, 1305031102.194330, 1305031102.226738]
    lines = ["# depth maps", "# file: 'rgbd_dataset_freiburg1_xyz.bag'", "# timestamp filename"]
    for stamp, image in zip(stamps, raw, strict=True):
        write_png(root / "depth" / f"{stamp:.6f}.png", image)
        lines.append(f"{stamp:.6f} depth/{stamp:.6f}.png")
    (root / "depth.txt").write_text("\n".join(lines) + "\n")
    camera = tmp_path / "fr1.json"
    camera.write_text(json.dumps({"fx": 517.3, "fy": 516.5, "cx": 318.6, "cy": 255.3, "sensor": "kinect"}))

    out = tmp_path / "tum.npz"
    meta = convert(root / "depth", out, intrinsics=str(camera))  # the depth/ folder: depth.txt above it
    rec = load_recording(out)
    np.testing.assert_array_equal(rec.depth[:, 0, 0], [1000, 2000, 3000])
    np.testing.assert_allclose(rec.timestamps, np.array(stamps) - stamps[0], atol=1e-6)
    assert meta["depth_scale_mm"] == 0.2 and meta["start_time"] == pytest.approx(stamps[0])
    assert rec.meta["sensor"] == "kinect"
    convert(root, out, intrinsics=str(camera), fps=10.0)  # a given rate replaces depth.txt's times
    np.testing.assert_allclose(load_recording(out).timestamps, [0.0, 0.1, 0.2])


def test_png_folder_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / "x.npz")
    folder = tmp_path / "png"
    write_png(folder / "0.png", np.zeros((4, 4), np.uint16))
    assert "pass --intrinsics fx,fy,cx,cy" in cli_error(["convert", str(folder), "--out", out], capsys)
    assert "is not four numbers" in cli_error(
        ["convert", str(folder), "--out", out, "--intrinsics", "1,2,x,4"], capsys)
    write_png(folder / "1.png", np.zeros((5, 4), np.uint16))
    assert "a recording has one image size" in cli_error(
        ["convert", str(folder), "--out", out, "--intrinsics", "1,2,3,4"], capsys)
    eight = tmp_path / "eight"
    write_png(eight / "0.png", np.zeros((4, 4), np.uint8))
    assert "single-channel 16-bit PNGs" in cli_error(
        ["convert", str(eight), "--out", out, "--intrinsics", "1,2,3,4"], capsys)
    assert "apply to PNG folders" in cli_error(
        ["convert", str(tmp_path / "a.cal.bin"), "--out", out, "--format", "stanford-tof",
         "--intrinsics", "1,2,3,4"], capsys)
    assert "does not exist" in cli_error(["convert", str(tmp_path / "none.bin"), "--out", out], capsys)


def test_recording_extras_are_saved_but_may_not_clash_with_the_contract(tmp_path: Path) -> None:
    from tracker.io.recording import RecordingError, save_recording

    args = (np.ones((2, 3, 4), np.uint16), (1.0, 1.0, 1.5, 1.0), [0.0, 0.1],
            {"sensor": "x", "fps": 10, "source": "test"})
    save_recording(tmp_path / "ok.npz", *args, extras={"gt_marker_ids": np.arange(3, dtype=np.int32)})
    with np.load(tmp_path / "ok.npz", allow_pickle=False) as npz:
        assert npz["gt_marker_ids"].tolist() == [0, 1, 2]
    with pytest.raises(RecordingError, match="extra key 'amplitude' clashes"):
        save_recording(tmp_path / "bad.npz", *args, extras={"amplitude": np.zeros((2, 3, 4), np.uint16)})
