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
- The MotionBuilder clips start with cgspeed's added T-pose (frame 0, a jump of 80-150
  degrees to frame 1). The 3dsMax clips here do not: their frame 0 continues smoothly into
  frame 1. The 43-joint clips start with an added all-zero pose and blend from it into the
  capture over the next four frames (a joint moves 20-25 degrees per frame, far beyond any
  real motion at 120 fps, then settles). `load_motion` therefore finds the added pose from
  the data (see `_added_lead_frames`) instead of trusting the family.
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

    def index(self, name: str) -> int:
        """Index of a joint by name; KeyError names the missing joint."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint named {name!r} in this skeleton") from None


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
    frame that became frame 0 (1 where an added T-pose or zero pose was dropped).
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
                expected = "OFFSET or '}'" if end_site else "OFFSET, CHANNELS, JOINT, End Site or '}'"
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
        raise tokens.fail(f"{tokens.where()} has {tokens.peek()!r} where ROOT or MOTION was expected")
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
            raise tokens.fail(
                f"{line} declares {count_tok} channels for joint {joint!r} but lists {listed}"
                f" followed by {tok!r}, which is not a new channel name"
            )
        found.append(tokens.take("a channel name"))
    return tuple(found)


def _parse_motion(path: Path, lines: list[str], first: int, n_channels: int) -> tuple[float, np.ndarray]:
    """Read 'Frames:', 'Frame Time:' and the frame lines that follow the MOTION line."""

    def fail(problem: str) -> BvhError:
        return BvhError(f"Cannot read BVH file {path}: {problem}.")

    body = [(n + 1, line) for n, line in enumerate(lines[first:], start=first) if line.strip()]

    def header(i: int, label: str) -> str:
        if i >= len(body) or not body[i][1].strip().startswith(label):
            raise fail(f"the MOTION section lacks its '{label}' line")
        return body[i][1].strip()[len(label):].strip()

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
    cells = [line.split() for _, line in rows]
    for k, ((line_no, _), row) in enumerate(zip(rows, cells, strict=True)):
        if len(row) != n_channels:
            if k == len(rows) - 1 and len(row) < n_channels and len(rows) <= n_frames:
                raise fail(
                    f"line {line_no} stops after {len(row)} of the {n_channels} values of a"
                    " frame, so the file is truncated"
                )
            raise fail(
                f"line {line_no} has {len(row)} values but the HIERARCHY declares"
                f" {n_channels} channels"
            )
    if len(rows) != n_frames:
        hint = ", so the file is truncated" if len(rows) < n_frames else ""
        raise fail(f"the header says Frames: {n_frames} but {len(rows)} frames follow{hint}")
    try:
        values = np.array([v for row in cells for v in row], dtype=np.float64)
    except ValueError:
        line_no, bad = _first_non_number(rows, cells)
        raise fail(f"line {line_no} has {bad!r} where a number was expected") from None
    if not np.isfinite(values).all():
        line_no = rows[int(np.flatnonzero(~np.isfinite(values))[0]) // n_channels][0]
        raise fail(f"line {line_no} has a non-finite value")
    return frame_time, values.reshape(n_frames, n_channels)


def _first_non_number(rows: list[tuple[int, str]], cells: list[list[str]]) -> tuple[int, str]:
    for (line_no, _), row in zip(rows, cells, strict=True):
        for tok in row:
            try:
                float(tok)
            except ValueError:
                return line_no, tok
    raise AssertionError("every value parses")  # only called after a conversion failed


def parse_bvh(path: str | Path) -> BvhMotion:
    """Parse a BVH file and run forward kinematics on all its frames.

    Raises BvhError (a ValueError) with one sentence naming the file and the problem for a
    malformed file: unknown keyword, wrong channel count, non-numeric value, truncation.
    """
    path = Path(path)
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    motion_at = next((n for n, line in enumerate(lines) if line.split()[:1] == ["MOTION"]), None)
    if motion_at is None:
        raise BvhError(f"Cannot read BVH file {path}: it has no MOTION section.")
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


class _EndBelow(NamedTuple):
    """The first End Site in the subtree of a joint (finger chains are named differently)."""

    joint: str


class _Source(NamedTuple):
    """Where a landmark comes from: the mean position of `at`, the rotation of `turn`."""

    at: tuple[str | _EndBelow, ...]
    turn: str | _EndBelow


def _joint(name: str | _EndBelow) -> _Source:
    return _Source((name,), name)


def _mid(a: str, b: str, turn: str) -> _Source:
    return _Source((a, b), turn)


def _cgspeed_limbs(collar: str, shoulder: str, elbow: str, wrist: str, hand: str,
                   hip: str, knee: str, ankle: str, toe: str) -> dict[str, _Source]:
    """Both cgspeed namings give each limb with the same pattern of Left/Right names."""
    out: dict[str, _Source] = {}
    for side, prefix in (("l", "Left"), ("r", "Right")):
        def name(pattern: str) -> str:
            return pattern.format(s=prefix, c=prefix[0], lc=prefix[0].lower())
        out |= {
            f"{side}_clavicle": _joint(name(collar)),
            f"{side}_shoulder": _joint(name(shoulder)),
            f"{side}_elbow": _joint(name(elbow)),
            f"{side}_wrist": _joint(name(wrist)),
            f"{side}_hand_end": _joint(_EndBelow(name(hand))),
            f"{side}_hip": _joint(name(hip)),
            f"{side}_knee": _joint(name(knee)),
            f"{side}_ankle": _joint(name(ankle)),
            f"{side}_toe": _joint(name(toe)),
        }
    return out


def _daz_limbs() -> dict[str, _Source]:
    out: dict[str, _Source] = {}
    for s in "lr":
        out |= {
            f"{s}_clavicle": _joint(f"{s}Collar"),
            f"{s}_shoulder": _joint(f"{s}Shldr"),
            f"{s}_elbow": _joint(f"{s}ForeArm"),
            f"{s}_wrist": _joint(f"{s}Hand"),
            f"{s}_hand_end": _joint(_EndBelow(f"{s}Mid1")),
            f"{s}_hip": _joint(f"{s}Thigh"),
            f"{s}_knee": _joint(f"{s}Shin"),
            f"{s}_ankle": _joint(f"{s}Foot"),
            f"{s}_toe": _joint(_EndBelow(f"{s}Foot")),
        }
    return out


# What each canonical landmark is taken from, per family. A landmark's rotation is that of
# the joint it sits on (an End Site carries its parent's rotation); pelvis carries the root's.
#
# cgspeed MotionBuilder: pelvis = mid(LeftUpLeg, RightUpLeg) turned by Hips; lumbar = Spine
#   (top of the lower back, ~19 cm above the hips); chest = Spine1; neck_base = Neck, which
#   sits on Spine1 because these files drop the thorax length; skull_base = Head;
#   head_top = Head's End Site; clavicle = LeftShoulder, shoulder = LeftArm,
#   elbow = LeftForeArm, wrist = LeftHand; hand_end = the End Site below LeftFingerBase (its
#   chain is LeftHandIndex1 or LFingers depending on the clip; the wrist bone's length is
#   dropped, so this is only ~7 cm from the wrist); hip = LeftUpLeg, knee = LeftLeg,
#   ankle = LeftFoot, toe = LeftToeBase (ball of the foot, not the End Site at the tip).
# cgspeed 3dsMax (same tree, other names): pelvis = mid(LeftHip, RightHip) turned by Hips;
#   lumbar = Chest; chest = Chest2; neck_base = lowerneck (on Chest2, as above);
#   skull_base = Head; head_top = Head's End Site; clavicle = LeftCollar,
#   shoulder = LeftShoulder, elbow = LeftElbow, wrist = LeftWrist; hand_end = the End Site
#   below lhand (LFingers); hip = LeftHip, knee = LeftKnee, ankle = LeftAnkle, toe = LeftToe.
# 43-joint: pelvis = mid(lThigh, rThigh) turned by hip (lThigh hangs off lButtock);
#   lumbar = abdomen; chest = chest; neck_base = neck; skull_base = head; head_top = midpoint
#   of leftEye and rightEye turned by head (there is no head End Site; eye level is ~8 cm
#   above and in front of the head joint, short of the crown); clavicle = lCollar,
#   shoulder = lShldr, elbow = lForeArm, wrist = lHand; hand_end = the End Site of the
#   middle finger (below lMid1); hip = lThigh, knee = lShin, ankle = lFoot; toe = lFoot's
#   End Site (~13 cm in front of the ankle).
_FAMILIES: dict[str, dict[str, _Source]] = {
    "cgspeed_motionbuilder": {
        "pelvis": _mid("LeftUpLeg", "RightUpLeg", turn="Hips"),
        "lumbar": _joint("Spine"),
        "chest": _joint("Spine1"),
        "neck_base": _joint("Neck"),
        "skull_base": _joint("Head"),
        "head_top": _joint(_EndBelow("Head")),
        **_cgspeed_limbs("{s}Shoulder", "{s}Arm", "{s}ForeArm", "{s}Hand", "{s}FingerBase",
                         "{s}UpLeg", "{s}Leg", "{s}Foot", "{s}ToeBase"),
    },
    "cgspeed_3dsmax": {
        "pelvis": _mid("LeftHip", "RightHip", turn="Hips"),
        "lumbar": _joint("Chest"),
        "chest": _joint("Chest2"),
        "neck_base": _joint("lowerneck"),
        "skull_base": _joint("Head"),
        "head_top": _joint(_EndBelow("Head")),
        **_cgspeed_limbs("{s}Collar", "{s}Shoulder", "{s}Elbow", "{s}Wrist", "{lc}hand",
                         "{s}Hip", "{s}Knee", "{s}Ankle", "{s}Toe"),
    },
    "hip_abdomen_43": {
        "pelvis": _mid("lThigh", "rThigh", turn="hip"),
        "lumbar": _joint("abdomen"),
        "chest": _joint("chest"),
        "neck_base": _joint("neck"),
        "skull_base": _joint("head"),
        "head_top": _mid("leftEye", "rightEye", turn="head"),
        **_daz_limbs(),
    },
}

# Metres per file unit. cgspeed: 1/0.45 inch (README); the 43-joint files are centimetres
# (a thigh plus shin of 82 units is a plausible adult leg in cm, absurd in any other unit).
_METRES_PER_UNIT = {
    "cgspeed_motionbuilder": 0.0254 / 0.45,
    "cgspeed_3dsmax": 0.0254 / 0.45,
    "hip_abdomen_43": 0.01,
}


def _resolve(skeleton: BvhSkeleton, ref: str | _EndBelow) -> int | None:
    """Joint index of a mapping entry, or None if this skeleton lacks it."""
    if isinstance(ref, str):
        return skeleton.names.index(ref) if ref in skeleton.names else None
    if ref.joint not in skeleton.names:
        return None
    top = skeleton.names.index(ref.joint)
    inside = {top}
    for j in range(top + 1, len(skeleton.names)):  # a subtree is contiguous in file order
        if int(skeleton.parents[j]) not in inside:
            return None
        inside.add(j)
        if skeleton.names[j].endswith(_END_SUFFIX) and not skeleton.channels[j]:
            return j
    return None


def detect_family(skeleton: BvhSkeleton) -> str:
    """The naming family whose landmark mapping this skeleton satisfies completely."""
    for family, sources in _FAMILIES.items():
        refs = [r for src in sources.values() for r in (*src.at, src.turn)]
        if all(_resolve(skeleton, r) is not None for r in refs):
            return family
    raise KeyError(
        "the joint names match none of the known families (" + ", ".join(_FAMILIES) + ")"
    )


def _landmark_indices(skeleton: BvhSkeleton, family: str) -> tuple[np.ndarray, np.ndarray]:
    """(L, 2) joints averaged for each landmark's position, (L,) joint giving its rotation."""
    sources = _FAMILIES[family]
    at = np.array([[_resolve(skeleton, r) for r in (*sources[n].at, *sources[n].at)[:2]]
                   for n in LANDMARKS])
    turn = np.array([_resolve(skeleton, sources[n].turn) for n in LANDMARKS])
    return at, turn


def _added_lead_frames(values: np.ndarray) -> int:
    """How many leading frames are an added pose (and a blend out of it), not capture.

    cgspeed's T-pose and the 43-joint files' zero pose show up as a first frame-to-frame
    change far larger than the clip's typical one; a blend out of the added pose keeps
    changing fast for a few frames. Both are counted; a clip that starts in motion is not.
    """
    if values.shape[0] < 3:
        return 0
    jumps = np.abs(np.diff(values[:, 3:], axis=0)).max(axis=1)  # rotations; skip the root
    typical = float(np.median(jumps))
    threshold = max(10.0, 6.0 * typical)  # degrees per frame
    count = 0
    while count < len(jumps) - 1 and jumps[count] > threshold:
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
    at, turn = _landmark_indices(bvh.skeleton, family)
    scale = _METRES_PER_UNIT[family]
    first = _added_lead_frames(bvh.values)
    if bvh.n_frames - first < 2:
        raise BvhError(f"Cannot use BVH file {bvh.source}: it has fewer than two frames of motion.")
    positions = bvh.positions[first:, at].mean(axis=2) * scale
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
        rest_positions=bvh.rest_positions[at].mean(axis=1) * scale,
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


def _resample(positions: np.ndarray, rotations: np.ndarray, source_fps: float,
              fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample at t = k / fps over the clip's span: lerp positions, slerp rotations."""
    n_source = positions.shape[0]
    span = (n_source - 1) / source_fps
    times = np.arange(math.floor(span * fps + 1e-9) + 1) / fps
    grid = times * source_fps
    lo = np.minimum(np.floor(grid).astype(np.int64), n_source - 2)
    frac = (grid - lo)[:, None, None]
    new_positions = positions[lo] * (1.0 - frac) + positions[lo + 1] * frac
    source_times = np.arange(n_source, dtype=np.float64)
    new_rotations = np.stack(
        [Slerp(source_times, Rotation.from_matrix(rotations[:, k]))(grid).as_matrix()
         for k in range(rotations.shape[1])],
        axis=1,
    )
    return new_positions, new_rotations
