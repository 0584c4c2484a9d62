"""The side panel: measured / rendered / residual images, live plots and the stats line.

The images change with every shown frame; the plots only when the result store changes (they
span every tracked frame), so playback does not re-send them 25 times a second.
"""

from __future__ import annotations

import cv2
import numpy as np
import viser

from app import colours
from app.scene import BONES, Detection, detections_of
from app.session import ResultStore, Stored
from tracker.io.recording import Frame, Intrinsics

STAGES = ("preprocess", "search", "finish", "total")
IMAGES_LABEL = "measured · rendered · residual"
_STAGE_COLOURS = ("#2a9d8f", "#e76f51", "#8d99ae", "#264653")


OVERLAY_BONE = (255, 255, 255)


def draw_overlay(image: np.ndarray, intrinsics: Intrinsics, joints: np.ndarray | None,
                 joint_colours: np.ndarray | None, detections: list[Detection]) -> None:  # fmt: skip
    """Draw the shown skeleton (white bones, joints in their confidence colours, as in the 3-D
    view) and the detections (rings in their class colour, solid when accepted) onto one panel."""
    if joints is not None:
        uv = intrinsics.project(joints)
        for a, b in BONES:
            if np.isfinite(uv[[a, b]]).all():
                cv2.line(image, tuple(np.round(uv[a]).astype(int)), tuple(np.round(uv[b]).astype(int)),
                         OVERLAY_BONE, 1, cv2.LINE_AA)  # fmt: skip
        for p, colour in zip(uv, joint_colours, strict=True):
            if np.isfinite(p).all():
                centre = tuple(np.round(p).astype(int))
                cv2.circle(image, centre, 2, tuple(int(c) for c in colour), -1, cv2.LINE_AA)
    for d in detections:
        p = intrinsics.project(d.position)
        if np.isfinite(p).all():
            colour = colours.CLASS_COLOURS.get(d.label, (160, 160, 160))
            cv2.circle(image, tuple(np.round(p).astype(int)), 4, colour, -1 if d.status == "accepted" else 1,
                       cv2.LINE_AA)  # fmt: skip


def frame_images(frame: Frame, stored: Stored | None, skeleton: bool = True,
                 detections: bool = True) -> np.ndarray:  # fmt: skip
    """Measured depth | best rendered depth | residual, side by side, (H, 3W + 4, 3) uint8, each
    with the shown skeleton and the detections drawn over it when asked."""
    shape = frame.depth.shape
    measured = colours.depth_image(frame.depth, shape, 0.5, 5.0)
    rendered = np.zeros_like(measured)
    residual = np.zeros_like(measured)
    d = None if stored is None else stored.result.diagnostics
    if d is not None and d.rendered is not None:
        rendered = colours.depth_image(colours.resize_nearest(d.rendered, shape), shape, 0.5, 5.0)
        if d.residual is not None:
            truncation = stored.params.likelihood.truncation_m
            residual = colours.residual_colours(colours.resize_nearest(d.residual, shape), truncation)
    if stored is not None and stored.result.has_estimate and (skeleton or detections):
        joints = stored.joints if skeleton else None
        confidence = colours.confidence_colours(stored.result.estimate.joint_confidence)
        dets = detections_of(stored.result) if detections else []
        for panel in (measured, rendered, residual):
            draw_overlay(panel, frame.intrinsics, joints, confidence, dets)
    gap = np.full((shape[0], 2, 3), 255, np.uint8)
    return np.concatenate([measured, gap, rendered, gap, residual], axis=1)


def series(store: ResultStore, gt: np.ndarray | None) -> dict[str, np.ndarray]:
    """Per tracked frame: index, mean error of the shown joints (mm, NaN without ground truth),
    log-likelihood, whether the automatic start ran, and stage times (ms), as the plots show them."""
    items = [s for s in store.items() if s.result.has_estimate]
    index = [s.result.estimate.index for s in items]
    out: dict[str, np.ndarray] = {"frame": np.array(index, np.float64)}
    if gt is not None:
        err = [np.nanmean(np.linalg.norm(s.joints - gt[i], axis=1)) * 1000.0 if np.isfinite(gt[i]).any()
               else np.nan for s, i in zip(items, index, strict=True)]  # fmt: skip
        out["error_mm"] = np.array(err, np.float64)
    out["log_likelihood"] = np.array([s.result.estimate.log_likelihood for s in items], np.float64)
    out["started"] = np.array([s.result.estimate.status == "started" for s in items], bool)
    out["solver_iterations"] = np.array([s.result.diagnostics.solver_iterations for s in items], np.float64)
    out["solver_residual_mm"] = np.array([s.result.diagnostics.solver_residual_m * 1000.0 for s in items],
                                         np.float64)  # fmt: skip
    for stage in STAGES:
        out[stage] = np.array([s.result.diagnostics.timings.get(stage, 0.0) * 1000.0 for s in items],
                              np.float64)  # fmt: skip
    return out


CURSOR = {"label": "shown frame", "stroke": "#888888", "width": 1, "points": {"show": False}}


def with_cursor(x: np.ndarray, ys: tuple[np.ndarray, ...], shown: int) -> tuple[np.ndarray, ...]:
    """A plot's data with a vertical line at frame `shown`: the frame three times over (its values
    repeated, so the curves do not change) and a last series that rises from the lowest value to
    the highest there and lies on the lowest elsewhere (uPlot takes no NaN to leave gaps with)."""
    at = int(np.searchsorted(x, shown))
    source = min(at, len(x) - 1)  # a frame not plotted takes its right neighbour's values
    x3 = np.insert(x, at, [shown] * 3)
    ys3 = tuple(np.insert(y, at, [y[source]] * 3) for y in ys)
    finite = np.concatenate([y[np.isfinite(y)] for y in ys])
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    cursor = np.full(len(x3), lo)
    cursor[at + 1] = hi
    return (x3, *ys3, cursor)


class Panels:
    """A docked panel left of the scene with the images, plots and stats of the session."""

    def __init__(self, server: viser.ViserServer, has_truth: bool) -> None:
        gui = server.gui
        self.panel = gui.add_panel()
        with self.panel.add_tab("Views", viser.Icon.CHART_LINE):
            self.frame_text = gui.add_markdown("**frame** -")
            self.images = gui.add_image(
                np.zeros((8, 26, 3), np.uint8), label=IMAGES_LABEL, format="jpeg",
                jpeg_quality=90,
            )
            self.stats = gui.add_markdown("")
            x_scale = {"x": {"time": False}}
            axes = ({}, {"size": 64})  # room for the sign of large negative numbers
            empty3 = (np.zeros(1),) * 3
            self.error_plot = gui.add_uplot(
                empty3,
                ({"label": "frame"}, {"label": "joint error (mm)", "stroke": "#d62828", "width": 1.5},
                 CURSOR),
                title="mean joint error vs ground truth (mm)", scales=x_scale, axes=axes, height=150,
                visible=has_truth,
            )  # fmt: skip
            self.loglik_plot = gui.add_uplot(
                empty3,
                ({"label": "frame"}, {"label": "log-likelihood", "stroke": "#1d3557", "width": 1.5}, CURSOR),
                title="log-likelihood", scales=x_scale, axes=axes, height=150,
            )  # fmt: skip
            stage_series = tuple(
                {"label": f"{stage} (ms)", "stroke": colour, "width": 1.2}
                for stage, colour in zip(STAGES, _STAGE_COLOURS, strict=True)
            )
            self.time_plot = gui.add_uplot(
                (np.zeros(1),) * (len(STAGES) + 2), ({"label": "frame"}, *stage_series, CURSOR),
                title="time per stage (ms; automatic starts left out)", scales=x_scale, axes=axes,
                height=170,
            )  # fmt: skip
            self.solver_plot = gui.add_uplot(
                (np.zeros(1),) * 4,
                ({"label": "frame"}, {"label": "iterations", "stroke": "#6a4c93", "width": 1.2},
                 {"label": "residual (mm)", "stroke": "#f77f00", "width": 1.2}, CURSOR),
                title="ICP solver: iterations and RMS point-to-body distance (mm)", scales=x_scale,
                axes=axes, height=150,
            )  # fmt: skip
        self.panel.dock_left()
        self.panel.set_width(400)
        self._plotted: tuple[int, int] | None = None

    def remove(self) -> None:
        self.panel.remove()

    def show_frame(self, frame: Frame, stored: Stored | None, n_frames: int, skeleton: bool = True,
                   detections: bool = True) -> None:  # fmt: skip
        """The images (with the skeleton and detections over them, as the layers say) and the
        frame line of the shown frame."""
        status = "not tracked yet" if stored is None else stored.result.estimate.status
        self.frame_text.content = f"**frame {frame.index}** of {n_frames} · t = {frame.time:.2f} s · {status}"
        self.images.image = frame_images(frame, stored, skeleton, detections)
        self.images.label = f"frame {frame.index}: {IMAGES_LABEL}"  # the picture names its frame

    def update_plots(self, store: ResultStore, gt: np.ndarray | None, shown: int) -> None:
        """Re-send the plots when the store or the shown frame has changed since the last call."""
        if (store.version, shown) == self._plotted:
            return
        self._plotted = (store.version, shown)
        data = series(store, gt)
        if len(data["frame"]) == 0:
            return
        frame = data["frame"]
        if "error_mm" in data and np.isfinite(data["error_mm"]).any():
            ok = np.isfinite(data["error_mm"])  # uPlot wants no NaN: leave frames without truth out
            self.error_plot.data = with_cursor(frame[ok], (data["error_mm"][ok],), shown)
        self.loglik_plot.data = with_cursor(frame, (data["log_likelihood"],), shown)
        tracked = ~data["started"]  # an automatic start takes ten times a frame: it would flatten the rest
        if tracked.any():
            stages = tuple(data[stage][tracked] for stage in STAGES)
            self.time_plot.data = with_cursor(frame[tracked], stages, shown)
        solved = np.isfinite(data["solver_residual_mm"])  # frames the hill climb tracked have none
        if solved.any():
            self.solver_plot.data = with_cursor(
                frame[solved], (data["solver_iterations"][solved], data["solver_residual_mm"][solved]), shown
            )
