"""Body measurements: the numbers a skinned body is generated from.

Lengths are joint-centre to joint-centre, girths are circumferences measured with a tape,
all in metres. The defaults describe a 1.75 m adult; `BodyShape.for_height` scales them.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields, replace

DEFAULT_HEIGHT_M = 1.75


@dataclass(frozen=True)
class BodyShape:
    """Segment lengths and girths of one person (metres)."""

    height: float = DEFAULT_HEIGHT_M
    hip_width: float = 0.18  # between the two hip joint centres
    lumbar_height: float = 0.09  # hip centre to the lumbar joint
    spine_lower: float = 0.17  # lumbar joint to the thoracic joint
    spine_upper: float = 0.25  # thoracic joint to the base of the neck (C7)
    neck_length: float = 0.11  # base of the neck to the base of the skull
    head_center_height: float = 0.07  # base of the skull to the centre of the head
    shoulder_width: float = 0.36  # between the two shoulder joint centres
    upper_arm: float = 0.30
    forearm: float = 0.26
    hand: float = 0.18  # wrist to fingertip
    thigh: float = 0.43
    shin: float = 0.43
    ankle_height: float = 0.075  # ankle joint centre above the sole
    foot_length: float = 0.26
    head_girth: float = 0.57
    neck_girth: float = 0.37
    chest_girth: float = 0.96
    waist_girth: float = 0.82
    hip_girth: float = 0.96
    upper_arm_girth: float = 0.30
    forearm_girth: float = 0.26
    wrist_girth: float = 0.17
    thigh_girth: float = 0.54
    knee_girth: float = 0.37
    calf_girth: float = 0.36
    ankle_girth: float = 0.23

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"body measurement {f.name} must be a positive number, got {value!r}")

    @classmethod
    def for_height(cls, height: float) -> BodyShape:
        """The default proportions scaled to a person of the given standing height."""
        return cls().scaled(height / DEFAULT_HEIGHT_M)

    def scaled(self, factor: float) -> BodyShape:
        """Every length and girth multiplied by `factor` (a uniformly larger or smaller person)."""
        return BodyShape(**{k: v * factor for k, v in asdict(self).items()})

    def with_limbs(self, arm_factor: float = 1.0, leg_factor: float = 1.0) -> BodyShape:
        """Arm and leg lengths scaled separately (people differ most there)."""
        return replace(
            self,
            upper_arm=self.upper_arm * arm_factor,
            forearm=self.forearm * arm_factor,
            thigh=self.thigh * leg_factor,
            shin=self.shin * leg_factor,
        )

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> BodyShape:
        data = json.loads(text)
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown body measurements: {sorted(unknown)}")
        return cls(**data)


def ellipse_semi_axis(girth: float, depth_ratio: float) -> float:
    """Half-width a of an ellipse with half-depth depth_ratio * a and perimeter `girth`.

    Torso sections are ellipses, so a tape girth fixes their size once the depth/width ratio
    is assumed; Ramanujan's perimeter approximation is exact to a part in 10^4 here.
    """
    k = depth_ratio
    unit_perimeter = math.pi * (3 * (1 + k) - math.sqrt((3 + k) * (1 + 3 * k)))
    return girth / unit_perimeter
