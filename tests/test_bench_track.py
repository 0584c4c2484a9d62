"""The comparison table and plot of `bench track --compare`, from made-up rows."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import RECORDINGS

from tracker.bench.track import _overall, compare_table, markdown_table, plot_errors, variants
from tracker.params import TrackerParams


def _row(name: str, p_mb: float, p_co: float) -> dict:
    def tracker(p: float, worst: list) -> dict:
        return {"p_at_10cm": p, "mean_error_mm": 200 * (1 - p), "fps": 0.8, "accepted_per_frame": 0.5,
                "per_frame_worst_mm": worst, "per_frame_mean_mm": [w and w / 3 for w in worst]}

    lost = [60.0] * 10 + [400.0] * 20 + [None] * 2 + [380.0] * 8
    kept = [60.0] * 10 + [400.0] * 3 + [70.0] * 17 + [None] * 2 + [65.0] * 8
    return {"recording": name, "frames": 40, "joint_speed_m_s": 1.2,
            "model_based": tracker(p_mb, lost), "combined": tracker(p_co, kept)}


def test_variants_differ_only_in_using_detections() -> None:
    base = TrackerParams().replace_path("search.max_passes", 2)
    both = variants(base, compare=True)
    assert not both["model_based"].evidence.use and both["combined"].evidence.use
    assert both["model_based"].search == both["combined"].search == base.search
    assert variants(base, compare=False) == {"tracker": base}


def test_compare_table_puts_both_trackers_side_by_side() -> None:
    rows = [_row("walk", 0.80, 0.90), _row("reach", 0.60, 0.75)]
    summary = {"model_based": {"p_at_10cm": 0.70, "mean_error_mm": 60.0, "frames": 80},
               "combined": {"p_at_10cm": 0.825, "mean_error_mm": 35.0, "frames": 80}}
    lines = compare_table(rows, summary).splitlines()
    assert len(lines) == 2 + len(rows) + 1
    assert lines[2].startswith("| walk | 40 | 1.20 | 0.800 | 0.900 |")
    assert lines[-1].startswith("| **all** | 80 | | 0.700 | 0.825 | 60.0 | 35.0 |")


def test_noise_renderings_are_summed_up_per_recording() -> None:
    """Several noise renderings of one clip: a row each, and a table of their means, the range of
    combined minus model-based and how often combined is not behind."""
    rows = [_row("walk", 0.80, 0.90), _row("walk", 0.85, 0.84), _row("walk", 0.90, 0.95),
            _row("reach", 0.60, 0.75)]
    for k, row in enumerate(rows[:3]):
        row["noise"] = k
    summary = {name: _overall(rows, name) for name in ("model_based", "combined")}
    lines = compare_table(rows, summary).splitlines()
    assert lines[3].startswith("| walk (noise 1) | 40 | 1.20 | 0.850 | 0.840 |")
    assert lines[2].startswith("| walk | 40 |") and lines[5].startswith("| reach | 40 |")
    assert "| walk | 3 | 0.850 | 0.897 | -0.010 .. +0.100 | 2 of 3 |" in lines
    assert "| reach | 1 | 0.600 | 0.750 | +0.150 .. +0.150 | 1 of 1 |" in lines
    assert "noise" not in compare_table(rows[3:], summary)  # one rendering each: no second table


def test_noise_variants_change_only_the_seed() -> None:
    from tracker.bench.synth import ClipSpec
    from tracker.bench.track import _spec_key, noise_variant

    spec = ClipSpec("max_131_01.bvh", start_s=0.5, duration_s=4.0, seed=107, amplitude=False)
    assert noise_variant(spec, 0) is spec
    other = noise_variant(spec, 2)
    assert other.seed == spec.seed + 2000 and other.scene == spec.scene and other.clip == spec.clip
    assert _spec_key(other) != _spec_key(spec)


def test_single_tracker_table_reads_the_tracker_rows() -> None:
    """Without --compare each row holds one tracker's numbers under "tracker"."""
    rows = []
    for name, p in (("walk", 0.9), ("reach", 0.7)):
        row = _row(name, p, p)
        row["tracker"] = dict(row.pop("model_based"), hypotheses_per_frame=1400.0)
        del row["combined"]
        rows.append(row)
    lines = markdown_table(rows, _overall(rows, "tracker")).splitlines()
    assert lines[2] == "| walk | 40 | 0.900 | 20.0 | 0.80 | 1400 |"
    assert lines[-1] == "| **all** | 80 | 0.800 | 40.0 | | |"


def test_plot_draws_both_trackers(tmp_path: Path) -> None:
    path = tmp_path / "plot.png"
    plot_errors(_row("reach", 0.6, 0.75), path)
    img = cv2.imread(str(path))
    assert img.shape == (420, 900, 3)
    red = (img[..., 2] > 180) & (img[..., 1] < 90) & (img[..., 0] < 90)
    blue = (img[..., 0] > 150) & (img[..., 2] < 60)
    assert red.sum() > 500 and blue.sum() > 500
    # Late in the recording model-based is lost (high on the plot) and combined is not.
    late = slice(int(900 * 0.8), 880)
    rows_red, rows_blue = np.nonzero(red[:, late])[0], np.nonzero(blue[:, late])[0]
    assert rows_red.mean() < rows_blue.mean() - 100


def test_speed_bench_rows_and_table() -> None:
    from tracker.bench.speed import _merged, markdown, tracker_rates
    from tracker.io.recording import load_recording

    assert _merged({"a": 1, "g": {"x": 1, "y": 2}}, {"g": {"y": 3}}) == {"a": 1, "g": {"x": 1, "y": 3}}
    rec = load_recording(RECORDINGS / "walk.npz").first(3)
    assert len(rec) == 3
    quick_start = TrackerParams.from_dict({"init": {"fit_body": False, "limb_restarts": 0}})
    rows = tracker_rates({"walk": rec}, quick_start, {"model-based only": {"evidence": {"use": False}}})
    (row,) = rows
    assert row["frames"] == 3 and row["hypotheses_per_frame"] > 100
    # Rates only: which is faster, the start or a tracked frame, is for the benchmark to measure.
    assert row["fps"] > 0 and row["tracking_fps"] > 0 and row["cpu_seconds_per_frame"] > 0
    assert row["median_stage_ms"]["search"] > 0 and row["median_stage_ms"]["evidence"] == 0
    assert 0.0 <= row["p_at_10cm"] <= 1.0
    report = {"renderer": [{"variant": "naive, whole body", "batch": 1, "hypotheses_per_s": 800.0,
                            "speedup_vs_naive": 1.0}], "tracker": rows}
    table = markdown(report).splitlines()
    assert table[2] == "| naive, whole body | 800 | 1.00x |"
    assert table[-1].startswith("| model-based only | ")


def test_runs_split_over_clips_merge_into_one_comparison(tmp_path: Path) -> None:
    import json

    from tracker.bench.track import merge_compare

    runs = {"a": [_row("walk", 0.8, 0.9)], "b": [_row("reach", 0.6, 0.75), _row("jump", 0.7, 0.7)]}
    for name, rows in runs.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "compare.json").write_text(
            json.dumps({"params": TrackerParams().to_dict(), "rows": rows}))
    report = merge_compare(tmp_path / "all", [tmp_path / "a", tmp_path / "b"])
    assert [r["recording"] for r in report["rows"]] == ["jump", "reach", "walk"]
    assert abs(report["overall"]["combined"]["p_at_10cm"] - (0.9 + 0.75 + 0.7) / 3) < 1e-12
    assert (tmp_path / "all" / "compare_error.png").exists()
    assert "| reach | 40 |" in (tmp_path / "all" / "compare.md").read_text()


def test_call_costs_and_the_calls_of_a_tracked_frame(monkeypatch) -> None:
    """The cost line fitted through call times, and the calls a tracked frame makes.

    Each timed window still scores a real batch, but its time is made up from a known line per
    move, so the fit is checked against that line; measured costs (which a loaded machine can
    bend, even to a negative fixed part) are the benchmark's, `python -m tracker.bench speed`.
    """
    from tracker.bench import speed
    from tracker.bench.calls import CALL_SIZES, call_pattern, floor_ms, markdown
    from tracker.bench.speed import call_costs
    from tracker.io.recording import load_recording

    line = {"whole body": (2.0, 0.5), "arm": (1.5, 0.2), "forearm": (1.25, 0.05)}  # fixed, per hyp ms
    windows: list[int] = []

    def made_up_window(score, pool, n, at) -> float:
        errors = score(pool[:n])
        assert errors.shape == (n,) and np.isfinite(errors).all()
        fixed, per = list(line.values())[len(windows) // len(CALL_SIZES)]
        windows.append(n)
        return 1000.0 * n / (fixed + per * n)  # hypotheses/s

    monkeypatch.setattr(speed, "_window", made_up_window)
    costs = call_costs(seconds=0.0)
    assert windows == list(CALL_SIZES) * 3  # one window per call size and move
    assert [c["move"] for c in costs] == list(line)
    for c in costs:
        fixed, per = line[c["move"]]
        assert c["fixed_ms"] == pytest.approx(fixed) and c["per_hypothesis_ms"] == pytest.approx(per)
        assert c["call_ms"] == {str(n): pytest.approx(fixed + per * n) for n in CALL_SIZES}
    rec = load_recording(RECORDINGS / "walk.npz").first(3)
    quick_start = {"evidence": {"use": False}, "init": {"fit_body": False, "limb_restarts": 0}}
    pattern = call_pattern(rec, TrackerParams.from_dict(quick_start))
    assert pattern["frames"] == 2
    assert 20 < pattern["calls_per_frame"] < pattern["hypotheses_per_frame"]
    assert pattern["search_ms"] > 0
    assert floor_ms(costs, pattern) == pytest.approx(pattern["calls_per_frame"] * 1.25)
    assert "calls x smallest fixed cost" in markdown(costs, pattern)
