"""Association variants judged from the same tracked states: `python -m tracker bench association`.

Tracking runs one at a time cannot tell changes to association apart: one accept more or less
sends the tracker down another path, and one recording's P@10cm moves by several points between
runs whose scores differ in their last digits. Here the tracker follows each recording once
with its own parameters; at every frame with detections, association is replayed from that
frame's climb result with each variant's evidence parameters, and the pose each variant would
have kept is compared with the ground truth. Every variant starts from the same state, so what
differs is the variant's own doing, one frame at a time. What a frame's choice does to the
frames after it (a limb moved wrongly is followed on) is left out: only tracking runs show it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tracker.bench.report import DocsTarget
from tracker.evaluate.joints import THRESHOLD_MM
from tracker.evidence.association import Association
from tracker.io.recording import Frame, Recording
from tracker.likelihood.depth import DepthLikelihood
from tracker.observe.detect import Detection
from tracker.params import EvidenceParams, TrackerParams
from tracker.result import FrameResult
from tracker.search.climb import Objective, SearchResult
from tracker.tracker import Tracker

# The changes tried by tracking runs over the eleven benchmark recordings (docs/experiments.md,
# "Detections and association"), each of which those runs found worse than the default.
DEFAULT_VARIANTS: dict[str, dict] = {
    "default": {},
    "min_score 0.35": {"min_score": 0.35},
    "support_nats 80": {"support_nats": 80.0},
    "climb_passes 3": {"climb_passes": 3},
}
CLOSER_MM = 2.0  # a pose this much nearer the truth (mean over joints) or farther counts as moved


def variant_params(params: TrackerParams, changes: dict) -> EvidenceParams:
    """The tracker's evidence parameters with `changes` ({name: value}) applied and checked."""
    for key, value in changes.items():
        params = params.replace_path(f"evidence.{key}", value)
    return params.evidence


class ReplayingTracker(Tracker):
    """The tracker as it is, which after each frame's own association replays it per variant."""

    def __init__(self, params: TrackerParams, variants: dict[str, EvidenceParams]) -> None:
        super().__init__(params)
        self.variants = variants
        self.rows: list[dict] = []
        self._frame: Frame | None = None

    def step(self, frame: Frame) -> FrameResult:
        self._frame = frame
        return super().step(frame)

    def _associate(self, lik: DepthLikelihood, detections: list[Detection], result: SearchResult,
                   prior_fn: Objective | None, timings: dict[str, float],
                   image_size: tuple[int, int], evidence: EvidenceParams | None = None) -> Association:
        own = super()._associate(lik, detections, result, prior_fn, timings, image_size, evidence)
        truth = None if self._frame is None else self._frame.gt_joints
        if evidence is None and detections and truth is not None:
            row = {"frame": self._frame.index, "climb": self._scored(result.state, truth),
                   "variants": {}}
            for name, ep in self.variants.items():
                out = super()._associate(lik, detections, result, prior_fn, {}, image_size, ep)
                judged = self._scored(out.state, truth)
                judged.update(tried=sum(len(o.proposals) for o in out.outcomes),
                              accepted=sum(o.status == "accepted" for o in out.outcomes),
                              hypotheses=out.hypotheses,
                              as_tracked=bool(np.array_equal(out.state, own.state)))
                row["variants"][name] = judged
            if any(v["tried"] for v in row["variants"].values()):
                self.rows.append(row)
        return own

    def _scored(self, state: np.ndarray, truth: np.ndarray) -> dict:
        err_mm = 1000.0 * np.linalg.norm(self.model.joints(state[None])[0] - truth, axis=1)
        known = np.isfinite(err_mm)
        return {"error_mm": round(float(err_mm[known].mean()), 2),
                "within": int((err_mm[known] <= THRESHOLD_MM).sum()), "joints": int(known.sum())}


def replay(recording: Recording, params: TrackerParams, variants: dict[str, EvidenceParams]) -> list[dict]:
    """Per frame where some variant tried a correspondence: the climb's pose and each variant's
    associated pose against the ground truth, what each tried and accepted."""
    if recording.gt_joints is None:
        raise ValueError("the association benchmark needs a recording with ground-truth joints")
    tracker = ReplayingTracker(params, variants)
    try:
        for frame in recording:
            tracker.step(frame)
    finally:
        tracker.close()
    return tracker.rows


def summarise(rows: list[dict], names: list[str]) -> dict[str, dict]:
    """Per variant over the replayed frames, and "none" (the climb's pose, detections unused)."""
    def pooled(judged: list[dict]) -> dict:
        joints = sum(j["joints"] for j in judged)
        return {"error_mm": round(float(np.mean([j["error_mm"] for j in judged])), 2) if judged else None,
                "p_at_10cm": round(sum(j["within"] for j in judged) / joints, 4) if joints else None}

    out = {"none": {"frames": len(rows), **pooled([r["climb"] for r in rows])}}
    for name in names:
        judged = [r["variants"][name] for r in rows]
        moved = [j["error_mm"] - r["climb"]["error_mm"] for j, r in zip(judged, rows, strict=True)]
        out[name] = {
            "frames": len(rows), **pooled(judged),
            "tried": sum(j["tried"] for j in judged),
            "accepted": sum(j["accepted"] for j in judged),
            "closer": sum(m < -CLOSER_MM for m in moved),
            "farther": sum(m > CLOSER_MM for m in moved),
            "hypotheses_per_frame": round(float(np.mean([j["hypotheses"] for j in judged])), 1)
            if judged else 0.0,
            "as_tracked": sum(j["as_tracked"] for j in judged),
        }
    return out


def markdown(report: dict) -> str:
    lines = ["| recording | variant | frames | tried | accepted | closer | farther | mean mm | "
             "P@10cm | hypotheses/frame |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for rec in report["recordings"]:
        for name, s in rec["summary"].items():
            if name == "none":
                lines.append(f"| {rec['name']} | detections unused | {s['frames']} | | | | | "
                             f"{_num(s['error_mm'], '.1f')} | {_num(s['p_at_10cm'], '.3f')} | |")
            else:
                lines.append(f"| {rec['name']} | {name} | {s['frames']} | {s['tried']} | {s['accepted']} | "
                             f"{s['closer']} | {s['farther']} | {_num(s['error_mm'], '.1f')} | "
                             f"{_num(s['p_at_10cm'], '.3f')} | {s['hypotheses_per_frame']:.0f} |")
    return "\n".join(lines)


def _num(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def run_association_bench(out_dir: Path, params: TrackerParams, recordings: dict[str, Recording],
                          variants: dict[str, dict] | None = None, docs: DocsTarget | None = None) -> dict:
    """Replay every variant on every recording; write association.json and association.md (and
    with `docs` the table into the "association" section of that benchmarks file)."""
    changes = DEFAULT_VARIANTS if variants is None else variants
    evidence = {name: variant_params(params, c) for name, c in changes.items()}
    report: dict = {"params": params.to_dict(), "variants": changes, "recordings": []}
    for name, rec in recordings.items():
        rows = replay(rec, params, evidence)
        report["recordings"].append({"name": name, "frames": len(rec), "rows": rows,
                                     "summary": summarise(rows, list(evidence))})
        print(f"{name}: {len(rows)} frames replayed", flush=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "association.json").write_text(json.dumps(report, indent=1))
    table = markdown(report)
    (out_dir / "association.md").write_text(table + "\n")
    print(table)
    if docs is not None:
        docs.write("association", table)
    return report
