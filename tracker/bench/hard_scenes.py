"""Hard scenes for the robustness benchmark: generated recordings with ground truth in which the
subject leaves the view, shares it with clutter or another person, is partly hidden, is seen
through heavy noise, sits, stands side-on, or stands very close or far.

Each scene is defined once for any length: `hard_scenes(frames)` scales the timed parts (when
the subject leaves, how long it sits). `make_scene_recording` renders one from a motion clip, or,
without a motion folder, from a generated swaying motion at half resolution for quick tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from tracker.bench.synth import (
    Box,
    Bystander,
    ClipSpec,
    Excursion,
    Props,
    Scene,
    SensorModel,
    generate,
    render_recording,
    sway_motion,
)
from tracker.model.body import BodyModel
from tracker.model.shape import BodyShape

SUBJECT = BodyShape.for_height(1.72)  # not the tracker's default body, so the fit is exercised
WALK_CLIP = "mb_12_03_walk.bvh"
REACH_CLIP = "daz_14_08_first1500.bvh"
HALF_FOV_TAN = 0.4  # tan(21.8 deg): half the SR4000's horizontal view per metre of distance


@dataclass(frozen=True)
class HardScene:
    """One hard scene: where everything stands, what the sensor does, which clip moves the subject."""

    name: str
    what: str  # one line for tables
    scene: Scene
    props: Props = field(default_factory=Props)
    sensor: SensorModel = field(default_factory=SensorModel)
    clip: str = REACH_CLIP
    start_s: float = 1.0


def _room(distance_m: float = 3.0, wall_m: float = 4.9, **changes: object) -> Scene:
    return Scene(subject_distance_m=distance_m, wall_distance_m=wall_m, camera_height_m=1.0,
                 camera_tilt_deg=0.0, max_travel_m=0.6, subject_shape=SUBJECT, **changes)  # fmt: skip


def hard_scenes(frames: int) -> dict[str, HardScene]:
    """Every hard scene, its timed events placed for a recording of `frames` frames."""
    away = 3.0 * HALF_FOV_TAN + 0.9  # the whole body (arms out) beyond the edge of the view at 3 m
    leave = Excursion(start=frames // 4, ramp=max(1, frames // 8), hold=max(3, frames // 6), lateral_m=away)
    jump = Excursion(start=max(2, frames // 3), ramp=1, hold=frames, lateral_m=0.7)  # never jumps back
    scenes = [
        HardScene("walk_out", "walks out of view to the side and comes back", _room(), Props(excursion=leave),
                  clip=WALK_CLIP, start_s=0.5),
        HardScene("bystander", "a second person stands still 1 m behind, to the side", _room(),
                  Props(bystander=Bystander(lateral_m=-0.9, distance_m=4.0))),
        HardScene("box_behind", "a box stands in the background beside the subject", _room(),
                  Props(boxes=(Box(0.75, 3.6, width_m=0.6, height_m=1.1, depth_m=0.5),))),
        HardScene("legs_hidden", "a box in front hides the legs below the knees", _room(),
                  Props(boxes=(Box(0.0, 2.2, width_m=1.4, height_m=0.55, depth_m=0.3),)),
                  clip=WALK_CLIP, start_s=0.5),
        HardScene("frame_gap", "the stream skips: the subject is suddenly 0.7 m to the side", _room(),
                  Props(excursion=jump)),
        HardScene("noisy", "three times the range noise and 10% dropouts", _room(),
                  sensor=SensorModel(noise_m=0.012, dropout=0.10)),
        HardScene("seated", "starts seated on a chair, stands up", _room(),
                  Props(seated_frames=max(2, frames // 4), stand_up_frames=max(3, frames // 5))),
        HardScene("side_on", "turned 90 degrees, side to the camera", _room(heading_deg=90.0),
                  clip=WALK_CLIP, start_s=0.5),
        HardScene("close", "1.2 m from the camera: head and feet outside the image", _room(1.2, 3.5)),
        HardScene("far", "4.5 m from the camera, wall beyond the sensor's range", _room(4.5, 5.6)),
    ]  # fmt: skip
    return {s.name: s for s in scenes}


def make_scene_recording(hard: HardScene, frames: int, path: Path, motion_dir: Path | None = None,
                         seed: int = 0) -> dict:  # fmt: skip
    """Render `hard` as a recording of `frames` frames at `path`; returns its meta.

    With `motion_dir` the subject moves as in its clip at the sensor's full size; without, it
    sways in place (sway_motion) at half the size, which takes seconds, not minutes.
    """
    if motion_dir is not None:
        spec = ClipSpec(hard.clip, start_s=hard.start_s, duration_s=frames / hard.sensor.fps,
                        scene=hard.scene, seed=seed, amplitude=False)  # fmt: skip
        return generate(spec, motion_dir, path, sensor=hard.sensor, props=hard.props)
    sensor = replace(hard.sensor, width=hard.sensor.width // 2, height=hard.sensor.height // 2)
    model = BodyModel(hard.scene.subject_shape)
    states = sway_motion(model, hard.scene, frames)
    source = {"source": "synthetic, swaying in place", "scene_name": hard.name}
    return render_recording(model, states, hard.scene, sensor, path, seed, source, amplitude=False,
                            props=hard.props)  # fmt: skip
