"""A batch's figures: one row per recording (frames, frames/s, how many frames had each status,
P@10cm and mean error where there is ground truth) and the pooled row over all of them, written
as DIR/summary.csv and DIR/summary.json.

Pooled P@10cm and mean error are over all joint-frames of all recordings (not a mean of the
recordings' figures), so a long recording weighs what its frames weigh; that is why each row
keeps its joint-frame counts.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tracker.batch import BatchError
from tracker.io.atomic import write_text_atomic
from tracker.io.recording import Recording
from tracker.io.results import TrackResult

FRAME_STATUSES = ("tracking", "started", "lost", "no_subject", "untracked")
"""A result's per-frame `status` values (tracker.result), counted per recording."""
OUTCOMES = ("tracked", "skipped", "failed")
"""What this run did with a recording: tracked it, found it done before, or failed on it."""
COLUMNS = ("name", "outcome", "frames", "seconds", "fps", *FRAME_STATUSES, "gt_frames", "p_at_10cm",
           "mean_error_mm", "gt_joint_frames", "scored_joint_frames", "within_joint_frames",
           "source", "error")  # fmt: skip
"""summary.csv's columns; summary.json's rows have the same keys."""
POOLED_NAME = "(all)"


def recording_row(name: str, source: str, rec: Recording, result: TrackResult) -> dict[str, Any]:
    """The summary row of a recording just tracked (outcome "tracked")."""
    from tracker.evaluate.joints import EvaluationError, evaluate

    statuses = result.extras.get("status", np.full(len(result), "untracked"))
    seconds = float(result.frame_seconds.sum())
    row: dict[str, Any] = {
        **empty_row(name, source, "tracked"),
        "frames": len(result), "seconds": seconds, "fps": len(result) / seconds if seconds > 0 else None,
        **{s: int(np.count_nonzero(statuses == s)) for s in FRAME_STATUSES},
    }  # fmt: skip
    if rec.gt_joints is not None:
        try:
            scores = evaluate(result, rec)
        except EvaluationError:  # ground truth all NaN: nothing to score
            return row
        n_gt = sum(j["frames"] for j in scores["per_joint"].values())
        row.update(gt_frames=scores["frames"], p_at_10cm=scores["p_at_10cm"],
                   mean_error_mm=scores["mean_error_mm"], gt_joint_frames=n_gt,
                   scored_joint_frames=n_gt - scores["missing"],
                   within_joint_frames=round((scores["p_at_10cm"] or 0.0) * n_gt))  # fmt: skip
    return row


def empty_row(name: str, source: str, outcome: str, error: str | None = None) -> dict[str, Any]:
    """A row with no figures: the start of every row, and all of a failed one's."""
    row: dict[str, Any] = dict.fromkeys(COLUMNS)
    row.update(name=name, outcome=outcome, source=source, error=error)
    return row


def pooled(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The figures over every recording with figures; counts of the outcomes besides."""
    done = [r for r in rows if r["outcome"] != "failed"]

    def total(key: str) -> Any:
        values = [r[key] for r in done if r[key] is not None]
        return sum(values) if values else None

    row = empty_row(POOLED_NAME, "", "")
    for key in ("frames", "seconds", *FRAME_STATUSES, "gt_frames", "gt_joint_frames",
                "scored_joint_frames", "within_joint_frames"):  # fmt: skip
        row[key] = total(key)
    if row["seconds"]:
        row["fps"] = row["frames"] / row["seconds"]
    if row["gt_joint_frames"]:
        row["p_at_10cm"] = row["within_joint_frames"] / row["gt_joint_frames"]
    scored = [r for r in done if r["scored_joint_frames"] and r["mean_error_mm"] is not None]
    if scored:
        row["mean_error_mm"] = (sum(r["mean_error_mm"] * r["scored_joint_frames"] for r in scored)
                                / sum(r["scored_joint_frames"] for r in scored))
    row["outcome"] = ", ".join(f"{sum(r['outcome'] == o for r in rows)} {o}" for o in OUTCOMES)
    return row


def write_summary(out_dir: Path, rows: Sequence[dict[str, Any]]) -> tuple[Path, Path]:
    """summary.csv (the rows, then the pooled row) and summary.json ({"recordings": rows,
    "pooled": row}), each written atomically; returns their paths."""
    rows = sorted(rows, key=lambda r: r["name"])
    total = pooled(rows)
    text = io.StringIO()
    writer = csv.DictWriter(text, COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: _csv_value(v) for k, v in r.items()} for r in [*rows, total])
    csv_path, json_path = out_dir / "summary.csv", out_dir / "summary.json"
    try:
        write_text_atomic(csv_path, text.getvalue())
        write_text_atomic(json_path, json.dumps({"recordings": list(rows), "pooled": total}, indent=1) + "\n")
    except OSError as exc:
        raise BatchError(f"cannot write the summary in {out_dir} ({exc.strerror or exc}); check the "
                         "folder.") from None
    return csv_path, json_path


def _csv_value(value: Any) -> Any:
    """Empty for no value; floats to six significant digits, enough for any figure here."""
    if value is None:
        return ""
    return format(value, ".6g") if isinstance(value, float) else value
