"""Read BVH motion clips and map them onto one canonical set of body landmarks.

The clips in shared/motion come in three joint-naming families (see its README): cgspeed's
MotionBuilder and 3dsMax namings of the CMU skeleton, and a 43-joint hip/abdomen/chest
skeleton. `parse_bvh` reads any BVH file and runs forward kinematics; `load_motion` turns a
clip of a known family into `Motion`: the same 24 landmarks, in metres, whatever the family.

Checked against every clip in shared/motion (offsets of the zero pose):

- All three families are Y up, and at rest the subject faces +Z with +X on the subject's
  own left: every Left*/l* joint has a positive X offset from its parent chain's midline
  (hips, collars, shoulders; the 43-joint eyes too), and toe End Sites point to +Z.
- The zero (rest) poses differ. MotionBuilder: arms straight out along +-X, legs splayed
  about 20 degrees outwards (the CMU ASF rest pose). 3dsMax: legs splayed the same way but
  the arms hang straight down (elbow and wrist offsets are along -Y), and its arm joints
  use channel order Z X Y where everything else in cgspeed files is Z Y X. 43-joint: arms
  out along +-X with the forearms angled slightly forwards, legs nearly straight down.
- The MotionBuilder clips start with cgspeed's added T-pose (frame 0; some joint turns
  90-180 degrees to frame 1). The 3dsMax clips here do not, whatever the README says: their
  frame 0 runs smoothly into frame 1. The 43-joint clips start with an added near-zero pose
  and blend out of it over frames 1-4 (joints still turn 6-28 degrees a frame, landmarks
  move at 7 m/s or more), so their first five frames are not capture. `load_motion` finds
  such lead frames in the data (`_added_lead_frames`) rather than trusting the family.
- The 43-joint skeleton is the same in all seven clips (subjects 02, 05, 13 and 14): the
  motion was retargeted onto one figure, so its bone lengths are not the subject's.
- The CMU roots (Hips) sit about 9 cm above the hip joints (which hang off LHipJoint and
  RHipJoint) and the 43-joint root (hip) about 3 cm below them, so `pelvis` is always
  computed as the midpoint of the two hip joints, never taken from the root.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

LANDMARKS: tuple[str, ...] = (
    "pelvis", "lumbar", "chest", "neck_base", "skull_base", "head_top",
    "l_clavicle", "l_shoulder", "l_elbow", "l_wrist", "l_hand_end",
    "r_clavicle", "r_shoulder", "r_elbow", "r_wrist", "r_hand_end",
    "l_hip", "l_knee", "l_ankle", "l_toe",
    "r_hip", "r_knee", "r_ankle", "r_toe",
)  # fmt: skip

_CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_END_SUFFIX = "_End"  # an End Site below joint X is named X_End in a BvhSkeleton


class BvhError(ValueError):
    """A BVH file that cannot be read; the message names the file and what is wrong with it."""


@dataclass(frozen=True)
class BvhSkeleton:
    """The HIERARCHY of a BVH file, joints in file order (a parent precedes its children).

    names: joint names; an End Site below joint X is named "X_End".
    parents: (J,) int, index of each joint's parent, -1 for a root.
    offsets: (J, 3) float64, offset from the parent in file units.
    channels: per joint, its channel names in file order (empty for End Sites).
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)


@dataclass(frozen=True)
class BvhMotion:
    """A parsed BVH file with forward kinematics done for every frame, in file units.

    values: (T, C) channel values as written (degrees for rotations).
    positions: (T, J, 3) world position of every joint (End Sites included).
    rotations: (T, J, 3, 3) world rotation of every joint; identity in the zero pose.
    rest_positions: (J, 3) world positions with every channel zero.
    """

    source: Path
    skeleton: BvhSkeleton
    frame_time: float
    values: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    rest_positions: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])


@dataclass(frozen=True)
class Motion:
    """A clip as the canonical landmarks, metres, Y up, subject facing +Z at rest.

    positions: (T, L, 3) float64; rotations: (T, L, 3, 3) float64, the world rotation of
    the BVH joint each landmark comes from, relative to the file's zero pose (so identity
    when every channel is zero, which is `rest_positions`, (L, 3)). first_frame: the file
    frame that became frame 0, after an added T-pose or zero pose (and its blend) is dropped.
    """

    names: tuple[str, ...]
    positions: np.ndarray
    rotations: np.ndarray
    rest_positions: np.ndarray
    fps: float
    family: str
    source: str
    first_frame: int

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.n_frames - 1) / self.fps


# --- parsing -----------------------------------------------------------------------------


class _Tokens:
    """The HIERARCHY as a token stream that remembers line numbers for error messages."""

    def __init__(self, path: Path, lines: list[str]) -> None:
        self.path = path
        self.items = [(tok, n + 1) for n, line in enumerate(lines) for tok in line.split()]
        self.pos = 0

    def fail(self, problem: str) -> BvhError:
        return BvhError(f"Cannot read BVH file {self.path}: {problem}.")

    def where(self) -> str:
        if self.pos < len(self.items):
            return f"line {self.items[self.pos][1]}"
        return "the end of the HIERARCHY"

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def take(self, what: str) -> str:
        tok = self.peek()
        if tok is None:
            raise self.fail(f"the HIERARCHY ends where {what} was expected")
        self.pos += 1
        return tok

    def expect(self, word: str) -> None:
        line = self.where()
        tok = self.take(f"'{word}'")
        if tok != word:
            raise self.fail(f"{line} has {tok!r} where '{word}' was expected")

    def number(self, what: str) -> float:
        line = self.where()
        tok = self.take(what)
        try:
            value = float(tok)
        except ValueError:
            raise self.fail(f"{line} has {tok!r} where {what} (a number) was expected") from None
        if not math.isfinite(value):
            raise self.fail(f"{line} has a non-finite {what} {tok!r}")
        return value


def _parse_hierarchy(tokens: _Tokens) -> BvhSkeleton:
    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float]] = []
    channels: list[tuple[str, ...]] = []

    def joint(name: str, parent: int, end_site: bool) -> None:
        if name in names:
            raise tokens.fail(f"joint name {name!r} appears twice")
        me = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append((0.0, 0.0, 0.0))
        channels.append(())
        seen_offset = False
        tokens.expect("{")
        while True:
            line = tokens.where()
            tok = tokens.take(f"the closing '}}' of joint {name!r}")
            if tok == "}":
                break
            if tok == "OFFSET":
                what = f"an OFFSET value of joint {name!r}"
                offsets[me] = (tokens.number(what), tokens.number(what), tokens.number(what))
                seen_offset = True
            elif tok == "CHANNELS" and not end_site:
                channels[me] = _parse_channels(tokens, name, line)
            elif tok == "JOINT" and not end_site:
                joint(tokens.take("a joint name"), me, end_site=False)
            elif tok == "End" and not end_site:
                tokens.expect("Site")
                joint(name + _END_SUFFIX, me, end_site=True)
            else:
                expected = (
                    "OFFSET or '}'" if end_site else "OFFSET, CHANNELS, JOINT, End Site or '}'"
                )
                raise tokens.fail(
                    f"{line} has unknown keyword {tok!r} in joint {name!r} (expected {expected})"
                )
        if not seen_offset:
            raise tokens.fail(f"joint {name!r} has no OFFSET")

    tokens.expect("HIERARCHY")
    tokens.expect("ROOT")
    joint(tokens.take("the root joint's name"), -1, end_site=False)
    while tokens.peek() == "ROOT":
        tokens.pos += 1
        joint(tokens.take("the root joint's name"), -1, end_site=False)
    if tokens.peek() is not None:
        raise tokens.fail(
            f"{tokens.where()} has {tokens.peek()!r} where ROOT or MOTION was expected"
        )
    return BvhSkeleton(
        names=tuple(names),
        parents=np.array(parents, dtype=np.int64),
        offsets=np.array(offsets, dtype=np.float64),
        channels=tuple(channels),
    )


def _parse_channels(tokens: _Tokens, joint: str, line: str) -> tuple[str, ...]:
    count_tok = tokens.take(f"the channel count of joint {joint!r}")
    if not count_tok.isdigit():
        raise tokens.fail(f"{line} has channel count {count_tok!r} for joint {joint!r}")
    found: list[str] = []
    for _ in range(int(count_tok)):
        tok = tokens.peek()
        if tok not in _CHANNEL_NAMES or tok in found:
            listed = " ".join(found) or "none"
            after = "the end of the HIERARCHY" if tok is None else f"{tok!r}, not a channel name"
            raise tokens.fail(
                f"{line} declares {count_tok} channels for joint {joint!r} but lists {listed}"
                f" followed by {after}"
            )
        found.append(tokens.take("a channel name"))
    return tuple(found)


def _parse_motion(
    path: Path, lines: list[str], first: int, n_channels: int
) -> tuple[float, np.ndarray]:
    """Read 'Frames:', 'Frame Time:' and the frame lines that follow the MOTION line."""

    def fail(problem: str) -> BvhError:
        return BvhError(f"Cannot read BVH file {path}: {problem}.")

    body = [(n + 1, line) for n, line in enumerate(lines[first:], start=first) if line.strip()]

    def header(i: int, label: str) -> str:
        words = " ".join(body[i][1].split()) if i < len(body) else ""
        if not words.startswith(label):
            raise fail(f"the MOTION section lacks its '{label}' line")
        return words[len(label) :].strip()

    frames_tok = header(0, "Frames:")
    if not frames_tok.isdigit():
        raise fail(f"line {body[0][0]} has frame count {frames_tok!r}, not a whole number")
    n_frames = int(frames_tok)
    time_tok = header(1, "Frame Time:")
    try:
        frame_time = float(time_tok)
    except ValueError:
        raise fail(f"line {body[1][0]} has frame time {time_tok!r}, not a number") from None
    if not frame_time > 0 or not math.isfinite(frame_time):
        raise fail(f"line {body[1][0]} has frame time {time_tok!r}, which is not positive")

    rows = body[2:]
    if len(rows) > n_frames:
        raise fail(f"the header says Frames: {n_frames} but {len(rows)} frames follow")
    values = np.empty((n_frames, n_channels))
    for k, (line_no, line) in enumerate(rows):
        row = line.split()
        if len(row) != n_channels:
            if k == len(rows) - 1 and len(row) < n_channels:
                raise fail(
                    f"line {line_no} stops after {len(row)} of the {n_channels} values of a"
                    " frame, so the file is truncated"
                )
            raise fail(
                f"line {line_no} has {len(row)} values but the HIERARCHY declares"
                f" {n_channels} channels"
            )
        try:
            values[k] = np.asarray(row, dtype=np.float64)
        except ValueError as err:
            raise fail(f"line {line_no} holds a value that is not a number ({err})") from None
    if len(rows) < n_frames:
        raise fail(
            f"the header says Frames: {n_frames} but only {len(rows)} frames follow,"
            " so the file is truncated"
        )
    if not np.isfinite(values).all():
        line_no = rows[int(np.flatnonzero(~np.isfinite(values).all(axis=1))[0])][0]
        raise fail(f"line {line_no} has a non-finite value")
    return frame_time, values


def parse_bvh(path: str | Path) -> BvhMotion:
    """Parse a BVH file and run forward kinematics on all its frames.

    Raises BvhError (a ValueError) with one sentence naming the file and the problem for a
    malformed file: unknown keyword, wrong channel count, non-numeric value, truncation.
    """
    path = Path(path)
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    motion_at = next((n for n, line in enumerate(lines) if line.split()[:1] == ["MOTION"]), None)
    if motion_at is None:
        raise BvhError(
            f"Cannot read BVH file {path}: it has no MOTION line, so it is truncated or not BVH."
        )
    skeleton = _parse_hierarchy(_Tokens(path, lines[:motion_at]))
    if skeleton.n_channels == 0:
        raise BvhError(f"Cannot read BVH file {path}: its HIERARCHY declares no channels.")
    frame_time, values = _parse_motion(path, lines, motion_at + 1, skeleton.n_channels)
    positions, rotations = forward_kinematics(skeleton, values)
    rest, _ = forward_kinematics(skeleton, np.zeros((1, skeleton.n_channels)))
    return BvhMotion(path, skeleton, frame_time, values, positions, rotations, rest[0])


# --- forward kinematics ------------------------------------------------------------------


def _axis_rotations(axis: int, degrees: np.ndarray) -> np.ndarray:
    """(T,) angles -> (T, 3, 3) right-handed rotations about one coordinate axis."""
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((a.shape[0], 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[:, axis, axis] = 1.0
    out[:, i, i] = c
    out[:, j, j] = c
    out[:, i, j] = -s
    out[:, j, i] = s
    return out


def forward_kinematics(skeleton: BvhSkeleton, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, C) channel values -> world positions (T, J, 3) and rotations (T, J, 3, 3).

    BVH convention: a joint's local rotation is the product of its rotation channels in the
    order listed, R = R_first @ R_second @ R_third (intrinsic, degrees); its local
    translation is OFFSET plus any position channels. Vectorised over frames; one pass over
    the joints in file order, where parents come first.
    """
    values = np.asarray(values, dtype=np.float64)
    n_frames, n_joints = values.shape[0], len(skeleton.names)
    positions = np.empty((n_frames, n_joints, 3))
    rotations = np.empty((n_frames, n_joints, 3, 3))
    column = 0
    for j, (parent, channels) in enumerate(zip(skeleton.parents, skeleton.channels, strict=True)):
        translation = np.repeat(skeleton.offsets[j][None], n_frames, axis=0)
        local = np.broadcast_to(np.eye(3), (n_frames, 3, 3))
        for name in channels:
            axis = "XYZ".index(name[0])
            if name.endswith("position"):
                translation[:, axis] += values[:, column]
            else:
                local = local @ _axis_rotations(axis, values[:, column])
            column += 1
        if parent < 0:
            positions[:, j] = translation
            rotations[:, j] = local
        else:
            positions[:, j] = positions[:, parent] + np.einsum(
                "tij,tj->ti", rotations[:, parent], translation
            )
            rotations[:, j] = rotations[:, parent] @ local
    return positions, rotations


# --- families and canonical landmarks ----------------------------------------------------


class _TipBelow(NamedTuple):
    """The leaf (End Site) reached from a joint through first children: the tip of a chain
    whose joints are named differently from clip to clip (LeftHandIndex1 or LFingers)."""

    joint: str


class _Source(NamedTuple):
    """Where a landmark comes from: the mean position of `at`, the rotation of `turn`."""

    at: tuple[str | _TipBelow, ...]
    turn: str | _TipBelow


def _joint(name: str | _TipBelow) -> _Source:
    return _Source((name,), name)


def _mid(a: str, b: str, turn: str) -> _Source:
    return _Source((a, b), turn)


def _limbs(left: str, right: str, **patterns: str | _TipBelow) -> dict[str, _Source]:
    """Both sides of each limb landmark from one joint-name pattern; "{s}" is the side."""
    out: dict[str, _Source] = {}
    for side, s in (("l", left), ("r", right)):
        for part, pattern in patterns.items():
            if isinstance(pattern, _TipBelow):
                out[f"{side}_{part}"] = _joint(_TipBelow(pattern.joint.format(s=s)))
            else:
                out[f"{side}_{part}"] = _joint(pattern.format(s=s))
    return out


# What each canonical landmark is taken from. "tip of X" is the End Site reached from X
# through first children; "mid" is a midpoint. A landmark's rotation is that of the joint it
# sits on (an End Site carries its parent's), except pelvis (the root's: Hips or hip) and the
# 43-joint head_top (head's).
#
#   landmark    cgspeed MotionBuilder       cgspeed 3dsMax           43-joint
#   pelvis      mid LeftUpLeg, RightUpLeg   mid LeftHip, RightHip    mid lThigh, rThigh
#   lumbar      Spine                       Chest                    abdomen
#   chest       Spine1                      Chest2                   chest
#   neck_base   Neck                        lowerneck                neck
#   skull_base  Head                        Head                     head
#   head_top    tip of Head                 tip of Head              mid leftEye, rightEye
#   l_clavicle  LeftShoulder                LeftCollar               lCollar
#   l_shoulder  LeftArm                     LeftShoulder             lShldr
#   l_elbow     LeftForeArm                 LeftElbow                lForeArm
#   l_wrist     LeftHand                    LeftWrist                lHand
#   l_hand_end  tip of LeftHand             tip of LeftWrist         tip of lMid1
#   l_hip       LeftUpLeg                   LeftHip                  lThigh
#   l_knee      LeftLeg                     LeftKnee                 lShin
#   l_ankle     LeftFoot                    LeftAnkle                lFoot
#   l_toe       LeftToeBase                 LeftToe                  tip of lFoot
#   r_*         likewise with Right         likewise with Right      likewise with r
#
# Consequences of the files' own skeletons: cgspeed files drop the thorax length, so
# neck_base and both clavicles sit on chest (the clavicles on the midline), and the torso is
# about 12 cm short; MotionBuilder files also drop the wrist bone, so hand_end (through
# LeftFingerBase and LeftHandIndex1 or LFingers, by clip) is only ~7 cm past the wrist.
# cgspeed toe is the ball of the foot (its End Site is ~6 cm further); the 43-joint foot has
# only an End Site, ~13 cm ahead of the ankle. The 43-joint head has no End Site: head_top is
# eye level, ~8 cm above and ~8 cm in front of the head joint, short of the crown.
_FAMILIES: dict[str, dict[str, _Source]] = {
    "cgspeed_motionbuilder": {
        "pelvis": _mid("LeftUpLeg", "RightUpLeg", turn="Hips"),
        "lumbar": _joint("Spine"),
        "chest": _joint("Spine1"),
        "neck_base": _joint("Neck"),
        "skull_base": _joint("Head"),
        "head_top": _joint(_TipBelow("Head")),
        **_limbs(
            "Left",
            "Right",
            clavicle="{s}Shoulder",
            shoulder="{s}Arm",
            elbow="{s}ForeArm",
            wrist="{s}Hand",
            hand_end=_TipBelow("{s}Hand"),
            hip="{s}UpLeg",
            knee="{s}Leg",
            ankle="{s}Foot",
            toe="{s}ToeBase",
        ),
    },
    "cgspeed_3dsmax": {
        "pelvis": _mid("LeftHip", "RightHip", turn="Hips"),
        "lumbar": _joint("Chest"),
        "chest": _joint("Chest2"),
        "neck_base": _joint("lowerneck"),
        "skull_base": _joint("Head"),
        "head_top": _joint(_TipBelow("Head")),
        **_limbs(
            "Left",
            "Right",
            clavicle="{s}Collar",
            shoulder="{s}Shoulder",
            elbow="{s}Elbow",
            wrist="{s}Wrist",
            hand_end=_TipBelow("{s}Wrist"),
            hip="{s}Hip",
            knee="{s}Knee",
            ankle="{s}Ankle",
            toe="{s}Toe",
        ),
    },
    "hip_abdomen_43": {
        "pelvis": _mid("lThigh", "rThigh", turn="hip"),
        "lumbar": _joint("abdomen"),
        "chest": _joint("chest"),
        "neck_base": _joint("neck"),
        "skull_base": _joint("head"),
        "head_top": _mid("leftEye", "rightEye", turn="head"),
        **_limbs(
            "l",
            "r",
            clavicle="{s}Collar",
            shoulder="{s}Shldr",
            elbow="{s}ForeArm",
            wrist="{s}Hand",
            hand_end=_TipBelow("{s}Mid1"),
            hip="{s}Thigh",
            knee="{s}Shin",
            ankle="{s}Foot",
            toe=_TipBelow("{s}Foot"),
        ),
    },
}

# Metres per file unit. cgspeed: 1/0.45 inch (README); the 43-joint files are centimetres
# (a thigh plus shin of 82 units is a plausible adult leg in cm, absurd in any other unit).
_METRES_PER_UNIT = {
    "cgspeed_motionbuilder": 0.0254 / 0.45,
    "cgspeed_3dsmax": 0.0254 / 0.45,
    "hip_abdomen_43": 0.01,
}


def _resolve(skeleton: BvhSkeleton, ref: str | _TipBelow) -> int | None:
    """Joint index of a mapping entry, or None if this skeleton lacks it."""
    name = ref if isinstance(ref, str) else ref.joint
    if name not in skeleton.names:
        return None
    top = tip = skeleton.names.index(name)
    if isinstance(ref, str):
        return top
    # A joint's first child comes right after it in file order; follow them to a leaf.
    while tip + 1 < len(skeleton.names) and skeleton.parents[tip + 1] == tip:
        tip += 1
    return tip if tip != top else None


def detect_family(skeleton: BvhSkeleton) -> str:
    """The naming family whose landmark mapping this skeleton satisfies completely."""
    for family, sources in _FAMILIES.items():
        refs = [r for src in sources.values() for r in (*src.at, src.turn)]
        if all(_resolve(skeleton, r) is not None for r in refs):
            return family
    raise KeyError(
        "the joint names match none of the known families (" + ", ".join(_FAMILIES) + ")"
    )


def _landmark_weights(skeleton: BvhSkeleton, family: str) -> tuple[np.ndarray, np.ndarray]:
    """(L, J) weights averaging joints into landmark positions; (L,) joint giving rotations."""
    sources = _FAMILIES[family]
    weights = np.zeros((len(LANDMARKS), len(skeleton.names)))
    for row, name in enumerate(LANDMARKS):
        for ref in sources[name].at:
            weights[row, _resolve(skeleton, ref)] += 1.0 / len(sources[name].at)
    turn = np.array([_resolve(skeleton, sources[name].turn) for name in LANDMARKS])
    return weights, turn


def _added_lead_frames(rotations: np.ndarray) -> int:
    """How many leading frames are an added pose, or a blend out of one, rather than capture.

    Measured as the largest turn of any joint's world rotation from one frame to the next
    (so Euler-angle wrap-arounds do not count). An added pose shows as a first turn far
    beyond the clip's median one: 90-180 degrees for cgspeed's T-pose, over 20 for the
    43-joint zero pose, against medians of 1-3. The 43-joint clips then blend out of the
    zero pose over four frames that still turn 6-28 degrees (7 m/s at the hands), so frames
    are dropped until the first ordinary turn. A clip that starts in motion (the 3dsMax
    ones here) loses nothing.
    """
    cos = (np.einsum("tjab,tjab->tj", rotations[:-1], rotations[1:]) - 1.0) / 2.0
    turn = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max(axis=1)
    typical = float(np.median(turn))
    if turn[0] <= max(20.0, 5.0 * typical):
        return 0
    count = 1
    while count < len(turn) - 1 and turn[count] > max(4.0, 2.0 * typical):
        count += 1
    return count


def load_motion(path: str | Path, fps: float | None = None) -> Motion:
    """Load a clip of a known family as the canonical landmarks in metres (Y up).

    Drops an added first pose (see `_added_lead_frames`). With `fps`, resamples in time:
    positions linearly, rotations by slerp between the two neighbouring frames.
    """
    bvh = parse_bvh(path)
    try:
        family = detect_family(bvh.skeleton)
    except KeyError as err:
        raise BvhError(f"Cannot use BVH file {bvh.source}: {err.args[0]}.") from None
    if bvh.n_frames < 3:
        raise BvhError(f"Cannot use BVH file {bvh.source}: it has fewer than three frames.")
    weights, turn = _landmark_weights(bvh.skeleton, family)
    scale = _METRES_PER_UNIT[family]
    first = _added_lead_frames(bvh.rotations)
    positions = weights @ bvh.positions[first:] * scale
    rotations = bvh.rotations[first:, turn]
    source_fps = _frame_rate(bvh.frame_time)
    if fps is not None:
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        positions, rotations = _resample(positions, rotations, source_fps, fps)
    return Motion(
        names=LANDMARKS,
        positions=positions,
        rotations=rotations,
        rest_positions=weights @ bvh.rest_positions * scale,
        fps=float(fps) if fps is not None else source_fps,
        family=family,
        source=bvh.source.name,
        first_frame=first,
    )


def _frame_rate(frame_time: float) -> float:
    """1 / Frame Time, snapped to a whole rate: files print ".0083333" for 1/120 s."""
    rate = 1.0 / frame_time
    whole = round(rate)
    return float(whole) if whole > 0 and abs(rate - whole) < 1e-4 * rate else rate


def _resample(
    positions: np.ndarray, rotations: np.ndarray, source_fps: float, fps: float
) -> tuple[np.ndarray, np.ndarray]:
    """Sample at t = k / fps over the clip's span: lerp positions, slerp rotations."""
    n_source = positions.shape[0]
    span = (n_source - 1) / source_fps
    times = np.arange(math.floor(span * fps + 1e-9) + 1) / fps
    grid = np.minimum(times * source_fps, n_source - 1)  # in source frames
    lo = np.minimum(np.floor(grid).astype(np.int64), n_source - 2)
    frac = (grid - lo)[:, None, None]
    new_positions = positions[lo] * (1.0 - frac) + positions[lo + 1] * frac
    source_times = np.arange(n_source, dtype=np.float64)
    new_rotations = np.stack(
        [
            Slerp(source_times, Rotation.from_matrix(rotations[:, k]))(grid).as_matrix()
            for k in range(rotations.shape[1])
        ],
        axis=1,
    )
    return new_positions, new_rotations
