"""Which BVH joint drives which joint of a drawn character, found without a hand-written file.

Semantics: the character bone from ``parent(j)`` to ``j`` takes the direction of the BVH segment
from ``joints[parent(j)]`` to ``joints[j]``. So each character joint maps to the BVH joint at the
same place on the body: ``right_shoulder`` (top of the arm) to ``RightArm``, not the clavicle
``RightShoulder``; ``right_hip`` to ``RightUpLeg``; ``neck`` (AnimatedDrawings puts it in the middle
of the head) to ``Head``; ``root`` and ``hip`` to the BVH root.

How (docs/mocap.md, "Joint mapping"):

1. Both skeletons' joint names are read as (side, body part): case, separators, camel case, side
   prefixes and suffixes (``Left``, ``L_``, ``_l``, ``.L``, ``lhand``) and synonyms (hip/UpLeg/thigh,
   knee/Leg/shin/calf, foot/ankle, shoulder/Arm/UpperArm, elbow/ForeArm/LowerArm, hand/wrist...).
2. The BVH body is found on its skeleton, helped by the names: the pelvis (first branching joint),
   the chest (first branching joint of the upper body), the head chain, and per limb the middle
   joint (elbow, knee: by name, else the joint before the hand's first branching / the second joint
   down the leg), its nearest ancestor and descendant at a non-zero distance (upper arm, wrist;
   thigh, ankle). Rest positions give up (towards the head), forward (towards the toes) and so left
   (up x forward) where names give no side.
3. Each character joint takes the BVH joint of its (side, part); a character joint whose name says
   nothing is placed by the skeleton (the next part down its chain, its side from ``char_positions``).
4. Overrides (a YAML file, :func:`load_joint_overrides`) replace any entry.
"""
from __future__ import annotations

import dataclasses
import pathlib
import re
from typing import Dict, List, Mapping, NamedTuple, Optional, Tuple

import numpy as np

from ..core.errors import InputError
from ..core.skeleton import skeleton_order
from ..io.bvh import BVHMotion
from ..io.files import read_text

__all__ = ["JointMapping", "body_axes", "map_joints", "load_joint_overrides", "parse_joint_name"]

REASONS = ("name", "synonym", "topology", "override", "unmapped")

ARM = ("clavicle", "shoulder", "elbow", "wrist")
LEG = ("thigh", "knee", "ankle", "toe")

# Body part of a joint name with its side and numbers taken out, tried in order (first match wins):
# end sites and fingers before hands, forearms before arms, upper legs before legs.
_PARTS = [
    (None, r"(end|nub|tip|site|top)$|finger|thumb|index|middle|ring|pink|carpal|twist|roll"),
    ("toe", r"toe|ball"),
    ("clavicle", r"collar|clavicle|clav"),
    ("elbow", r"forearm|lowerarm|lowarm|elbow"),
    ("shoulder", r"upperarm|uparm|^arm$|shoulder|shldr|humerus"),
    ("wrist", r"hand|wrist|palm"),
    ("thigh", r"upleg|upperleg|thigh|femur"),
    ("knee", r"^leg$|lowerleg|lowleg|shin|calf|knee|tibia"),
    ("ankle", r"foot|ankle"),
    ("pelvis", r"^hips?$|pelvis"),
    ("root", r"^root$|^reference$"),
    ("neck", r"neck"),
    ("head", r"head|skull"),
    ("chest", r"chest|torso|thorax|ribcage"),
    ("spine", r"spine|back|abdomen|waist|belly"),
]
# Words a glued one-letter side may precede ("lhand", "rthigh").
_GLUED = {"hand", "wrist", "hip", "thigh", "knee", "foot", "ankle", "shoulder", "shldr", "elbow", "arm", "forearm",
          "uparm", "upperarm", "leg", "upleg", "shin", "collar", "clavicle", "toe", "fingers", "thumb", "buttock"}
# A four-legged character's front and hind legs ("right_hip_f", "knee_front_l"): variants of a limb part.
_FRONT, _BACK = {"f", "front", "fore"}, {"b", "back", "hind", "rear"}


class JointName(NamedTuple):
    """A joint name read: ``side`` "L", "R" or None; ``part`` (ARM, LEG or pelvis, spine, chest, neck,
    head, root) or None; ``key`` the name without side and numbers, lower case; ``variant`` the
    numbers and one-letter words (``left_hand3`` -> "3", ``right_hip_b`` -> "b")."""

    side: Optional[str]
    part: Optional[str]
    key: str
    variant: str


def parse_joint_name(name: str) -> JointName:
    """Read a joint name: ``LeftUpLeg`` -> (L, thigh), ``l_hip`` -> (L, thigh), ``thigh.R`` -> (R, thigh),
    ``mixamorig:RightForeArm`` -> (R, elbow), ``lhand`` -> (L, wrist), ``hip`` -> (None, pelvis)."""
    base = name.split(":")[-1].split("|")[-1]
    spaced = re.sub(r"([a-z0-9])([A-Z])", r"\1 \2", base)
    spaced = re.sub(r"([A-Z]+)([A-Z][a-z])", r"\1 \2", spaced)
    words = [w.lower() for w in re.split(r"[^A-Za-z0-9]+|(?<=[A-Za-z])(?=[0-9])|(?<=[0-9])(?=[A-Za-z])", spaced) if w]
    side = None
    rest: List[str] = []
    for w in words:
        s = {"l": "L", "left": "L", "r": "R", "right": "R"}.get(w)
        if s is None:
            m = re.fullmatch(r"(left|right)(\w+)", w)
            if m:
                s, w = ("L" if m.group(1) == "left" else "R"), m.group(2)
            elif len(w) > 3 and w[0] in "lr" and w[1:] in _GLUED:
                s, w = ("L" if w[0] == "l" else "R"), w[1:]
        if s is not None and side is None:
            side = s
            if w in ("l", "left", "r", "right"):
                continue
        rest.append(w)
    variant = [w for w in rest if w.isdigit() or len(w) == 1]
    words = [w for w in rest if w not in variant]
    # "front"/"back" are variants of a limb ("hip_back_l", "knee_front_r"), but words of the trunk
    # ("lower_back") and of the forearm.
    part = _part("".join(words), side)
    limb_words = [w for w in words if w not in _FRONT | _BACK]
    bare = _part("".join(limb_words), side)
    if len(limb_words) < len(words) and (bare in ARM or bare in LEG) and (bare == part or part not in ARM + LEG):
        variant += [w for w in words if w in _FRONT | _BACK]
        words, part = limb_words, bare
    return JointName(side, part, "".join(words), "".join(variant))


def _part(key: str, side: Optional[str]) -> Optional[str]:
    part = next((p for p, pattern in _PARTS if re.search(pattern, key)), None)
    if part == "pelvis" and side is not None:
        return "thigh"  # "right_hip", "LeftHip": the top of a leg
    if part is None and side is not None and re.search(r"hip|buttock", key) and not re.search(r"(end|nub|tip)$", key):
        return "thigh"  # "RHipJoint" (CMU's pelvis offset; the skeleton decides between it and its child)
    return part


@dataclasses.dataclass(frozen=True)
class JointMapping:
    """``joints``: character joint -> BVH joint (None: unmapped, the joint follows its parent);
    ``reasons``: how each was chosen, one of "name", "synonym", "topology", "override", "unmapped";
    ``parents``: the character's skeleton (for :meth:`describe`); ``notes``: what the mapping
    decided for the whole skeleton (six arms, four legs)."""

    joints: Dict[str, Optional[str]]
    reasons: Dict[str, str]
    parents: Dict[str, Optional[str]] = dataclasses.field(default_factory=dict)
    notes: Tuple[str, ...] = ()

    def segments(self) -> Dict[str, Optional[Tuple[str, str]]]:
        """Character joint -> the BVH segment ``(joints[parent], joints[j])`` that drives its bone, or
        None (the root, a joint or parent left unmapped, a segment of zero length: the bone turns with
        its parent).
        AnimatedDrawings' retarget files write this table by hand."""
        out: Dict[str, Optional[Tuple[str, str]]] = {}
        for j, b in self.joints.items():
            p = self.parents.get(j)
            a = self.joints.get(p) if p is not None else None
            out[j] = (a, b) if a is not None and b is not None and a != b else None
        return out

    def describe(self) -> str:
        """The table a user reads: character joint, BVH joint, how it was chosen, the segment it follows."""
        segs = self.segments()
        rows = [("character joint", "BVH joint", "how", "bone follows")]
        for j, b in self.joints.items():
            p = self.parents.get(j)
            seg = segs.get(j)
            follows = (f"{seg[0]} -> {seg[1]}" if seg else "" if p is None
                       else f"(turns with {p})")
            rows.append((j, b if b is not None else "-", self.reasons.get(j, ""), follows))
        widths = [max(len(r[i]) for r in rows) for i in range(4)]
        lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        return "\n".join(lines + [f"note: {n}" for n in self.notes])


# -- the BVH body ----------------------------------------------------------------------------------

class _Body:
    """The BVH skeleton's body parts, ``parts``: (part, side) -> joint index (side None on the trunk),
    and the body's axes from the rest pose."""

    def __init__(self, bvh: BVHMotion):
        self.bvh = bvh
        self.names = bvh.names
        self.parsed = [parse_joint_name(n) if not e else JointName(None, None, "end", "")
                       for n, e in zip(bvh.names, bvh.is_end_site)]
        self.parents = bvh.parents
        self.rest = bvh.rest_positions()
        self.children: List[List[int]] = [[] for _ in self.names]
        for j, p in enumerate(self.parents):
            if p >= 0:
                self.children[p].append(j)
        self.parts: Dict[Tuple[str, Optional[str]], int] = {}
        self.up: Optional[np.ndarray] = None     # towards the head, from the rest pose
        self.forward: Optional[np.ndarray] = None  # towards the toes, across up
        self.left: Optional[np.ndarray] = None   # up x forward
        self._find()

    # small tools on the tree
    def _subtree(self, j: int) -> List[int]:
        out, todo = [], [j]
        while todo:
            k = todo.pop()
            out.append(k)
            todo.extend(self.children[k])
        return out

    def _leaves(self, j: int) -> int:
        return sum(1 for k in self._subtree(j) if not self.children[k])

    def _dist(self, a: int, b: int) -> float:
        return float(np.linalg.norm(self.rest[a] - self.rest[b]))

    def _scale(self) -> float:
        return float(np.ptp(self.rest, axis=0).max()) or 1.0

    def _moved_up(self, j: int, stop: int) -> Optional[int]:
        """The nearest ancestor of ``j`` at a non-zero distance from it, not above ``stop`` (else None)."""
        eps = 1e-6 * self._scale()
        k = self.parents[j]
        while k >= 0 and k != stop and self._dist(k, j) <= eps:
            k = self.parents[k]
        return None if k < 0 or k == stop else int(k)

    def _named_up(self, j: int, stop: int, part: str) -> Optional[int]:
        """The nearest ancestor of ``j`` named as ``part``, at a non-zero distance, below ``stop``."""
        k = self.parents[j]
        while k >= 0 and k != stop:
            if self.parsed[k].part == part and self._dist(k, j) > 1e-6 * self._scale():
                return int(k)
            k = self.parents[k]
        return None

    def _moved_down(self, j: int) -> Optional[int]:
        """The nearest joint below ``j`` along its main chain at a non-zero distance (None if none)."""
        return next((k for k in self._chain(j)[1:] if self._dist(k, j) > 1e-6 * self._scale()), None)

    def _chain(self, j: int) -> List[int]:
        """``j`` and its descendants along the main chain: joints before end sites, then the most leaves."""
        out = [j]
        while self.children[out[-1]]:
            out.append(max(self.children[out[-1]], key=lambda c: (not self.bvh.is_end_site[c], self._leaves(c))))
        return out

    def _find(self) -> None:
        names = self.parsed
        root = 0
        pelvis = root
        while len(self.children[pelvis]) == 1:
            pelvis = self.children[pelvis][0]
        self.parts[("root", None)] = root
        self.parts[("pelvis", None)] = pelvis
        branches = [c for c in self.children[pelvis] if self._leaves(c)]
        if not branches:
            return
        named_head = [j for j, n in enumerate(names) if n.part == "head"]
        upper = next((c for c in branches if named_head and named_head[0] in self._subtree(c)),
                     max(branches, key=self._leaves))
        legs = [c for c in branches if c != upper]
        up = (self.rest[named_head[0]] if named_head else self.rest[self._subtree(upper)].mean(0)) - self.rest[pelvis]
        up = up / (np.linalg.norm(up) or 1.0)
        self.up = up
        chest = upper
        while len(self.children[chest]) == 1:
            chest = self.children[chest][0]
        self.parts[("chest", None)] = chest
        tops = [c for c in self.children[chest] if self._leaves(c)]
        if tops:
            head_top = max(tops, key=lambda c: (any(k in named_head for k in self._subtree(c)),
                                                max(float(self.rest[k] @ up) for k in self._subtree(c))))
            self._head(head_top)
            arms = [c for c in tops if c != head_top]
        else:
            arms = []
        # Forward: where the leg ends lie past the hips, the two sides' lateral parts cancelling.
        fwd = np.zeros(3)
        for leg in legs:
            end = self._chain(leg)[-1]
            d = self.rest[end] - self.rest[pelvis]
            fwd += d - (d @ up) * up
        if np.linalg.norm(fwd) > 1e-9:
            self.forward = fwd / np.linalg.norm(fwd)
            self.left = np.cross(up, self.forward)
        for limbs, base, kind in ((arms, chest, "arm"), (legs, pelvis, "leg")):
            for side, limb in self._sides(limbs, base):
                self._limb(limb, base, side, kind)

    def _sides(self, limbs: List[int], base: int) -> List[Tuple[str, int]]:
        """Each limb's side: from its joints' names where they say, else from the rest pose."""
        out = []
        for limb in limbs:
            sides = [self.parsed[k].side for k in self._subtree(limb) if self.parsed[k].side]
            side = max(set(sides), key=sides.count) if sides else None
            if side is None and self.left is not None:
                lateral = float((self.rest[self._subtree(limb)].mean(0) - self.rest[base]) @ self.left)
                side = "L" if lateral > 0 else "R" if lateral < 0 else None
            if side is not None:
                out.append((side, limb))
        return out

    def _head(self, top: int) -> None:
        chain = [k for k in self._chain(top) if not self.bvh.is_end_site[k]]
        chest = self.parts[("chest", None)]
        necks = [k for k in chain if self.parsed[k].part == "neck" and self._dist(k, chest) > 1e-6 * self._scale()]
        heads = [k for k in chain if self.parsed[k].part == "head"]
        if necks:
            self.parts[("neck", None)] = necks[0]
        head = heads[0] if heads else chain[-1] if chain else None
        if head is not None:
            self.parts[("head", None)] = head
            if ("neck", None) not in self.parts and len(chain) > 1 and chain[0] != head:
                self.parts[("neck", None)] = chain[0]

    def _limb(self, limb: int, base: int, side: str, kind: str) -> None:
        sub = self._subtree(limb)
        middle_part, top_part, end_part = ("elbow", "shoulder", "wrist") if kind == "arm" else ("knee", "thigh", "ankle")
        named = [k for k in self._chain(limb) if self.parsed[k].part == middle_part]
        if named:
            middle = named[0]
        elif kind == "arm":
            # The hand is the arm's first branching (fingers), else the last joint with channels.
            chain = [k for k in self._chain(limb) if not self.bvh.is_end_site[k]]
            hand = next((k for k in chain if len([c for c in self.children[k] if self._leaves(c)]) >= 2), chain[-1])
            middle = self._moved_up(hand, base)
        else:
            # The leg's first joint away from the pelvis is the thigh; the knee comes next.
            top = self._first_moved(limb, base)
            middle = self._moved_down(top) if top is not None else None
        if middle is None:
            return
        # Named parts first (so twist or roll joints between them are passed over), else the nearest joints.
        top = self._named_up(middle, base, top_part)
        top = top if top is not None else self._moved_up(middle, base)
        end = next((k for k in self._chain(middle)[1:] if self.parsed[k].part == end_part
                    and self._dist(k, middle) > 1e-6 * self._scale()), None)
        end = end if end is not None else self._moved_down(middle)
        for part, j in ((middle_part, middle), (top_part, top), (end_part, end)):
            if j is not None and j in sub:
                self.parts[(part, side)] = j
        if top is not None:
            clav = self._moved_up(top, base)
            if clav is not None and kind == "arm":
                self.parts[("clavicle", side)] = clav
        if end is not None and kind == "leg":
            toe = self._moved_down(end)
            if toe is not None and not self.bvh.is_end_site[toe]:
                self.parts[("toe", side)] = toe

    def _first_moved(self, limb: int, base: int) -> Optional[int]:
        eps = 1e-6 * self._scale()
        k = limb
        while self._dist(k, base) <= eps:
            kids = [c for c in self.children[k] if not self.bvh.is_end_site[c]]
            if not kids:
                return None
            k = max(kids, key=self._leaves)
        return int(k)

    def spine_between(self) -> Optional[int]:
        """A spine joint halfway between the pelvis and the chest (for a character ``spine``)."""
        chest, pelvis = self.parts.get(("chest", None)), self.parts[("pelvis", None)]
        if chest is None:
            return None
        path = []
        k = self.parents[chest]
        while k >= 0 and k != pelvis:
            path.append(int(k))
            k = self.parents[k]
        return path[len(path) // 2] if path else None


def body_axes(bvh: BVHMotion, frame: Optional[int] = None) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The BVH body's ``up``, ``forward`` and ``left`` unit vectors ``(3,)`` in file axes.

    ``up`` points from the pelvis to the head in the rest pose (the named head, else the upper body's
    centre): the file's vertical. With ``frame=None``, ``forward`` is the way the rest pose's toes
    point, made orthogonal to up (the legs' sideways parts cancel), and ``left = up x forward``:
    AnimatedDrawings' fair1 skeletons are z-up facing -y, CMU's y-up facing +z. With a frame index,
    left is the line from the right thigh to the left one in that frame (across up) and
    ``forward = left x up``: where the actor faces then (fair1's dab starts turned 159 degrees from
    its rest pose). The frontal plane is (left, up), the sagittal plane (forward, up).

    Raises:
        InputError: the skeleton has no legs reaching forward (no toes) or no upper body, or (with a
            frame) no thighs of both sides, naming the file.
    """
    body = _Body(bvh)
    if body.up is None or body.forward is None:
        raise InputError(f"{bvh.path}: cannot tell up and forward from the rest pose (expected a pelvis with an "
                         "upper body and legs whose ends reach forward, like toes)")
    up = body.up
    if frame is None:
        forward = body.forward - (body.forward @ up) * up
        forward /= np.linalg.norm(forward)
        return up, forward, np.cross(up, forward)
    if ("thigh", "L") not in body.parts or ("thigh", "R") not in body.parts:
        raise InputError(f"{bvh.path}: cannot tell the facing in frame {frame}: expected a left and a right thigh")
    from .projection import body_frames  # the one facing rule (the projection's, for every frame)

    try:
        B = body_frames(bvh.world_positions(frame)[0][None], up, [body.parts[("thigh", "L")]],
                        [body.parts[("thigh", "R")]])[0].numpy()  # rows left, up, forward
    except InputError:
        raise InputError(f"{bvh.path}: cannot tell the facing in frame {frame}: the thighs lie along the up "
                         "axis") from None
    return up, B[2], B[0]


# -- the character ---------------------------------------------------------------------------------

_NEXT = {**{a: b for a, b in zip(ARM, ARM[1:])}, **{a: b for a, b in zip(LEG, LEG[1:])}, "neck": "head"}
_GROUPS = {"chest": "trunk", "spine": "trunk", "neck": "head", "head": "head"}  # synonyms for the reason


def _check_character(char_names, char_parents, char_positions):
    names = list(char_names) if not isinstance(char_names, str) else None
    if not names or not all(isinstance(n, str) and n for n in names):
        raise InputError(f"char_names: expected a non-empty sequence of joint names, got {char_names!r}")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError(f"char_names: expected unique joint names, got {', '.join(dup)} more than once")
    if isinstance(char_parents, Mapping):
        missing = [n for n in names if n not in char_parents]
        if missing or set(char_parents) - set(names):
            raise InputError(f"char_parents: expected a parent (or None) for each of {', '.join(names)}; "
                             f"missing {', '.join(missing) or '-'}, unknown {', '.join(sorted(set(char_parents) - set(names))) or '-'}")
        parents = {n: char_parents[n] for n in names}
    else:
        seq = list(char_parents)
        if len(seq) != len(names):
            raise InputError(f"char_parents: expected {len(names)} parents (one per joint), got {len(seq)}")
        parents = {}
        for n, p in zip(names, seq):
            if isinstance(p, (int, np.integer)) and not isinstance(p, bool):
                if not -1 <= p < len(names):
                    raise InputError(f"char_parents: joint {n!r}: parent index {p} outside [-1, {len(names)})")
                p = None if p < 0 else names[p]
            parents[n] = p
    order = skeleton_order(parents, "char_parents")
    positions = None
    if char_positions is not None:
        if isinstance(char_positions, Mapping):
            missing = [n for n in names if n not in char_positions]
            if missing:
                raise InputError(f"char_positions: expected (x, y) for every joint, missing {', '.join(missing)}")
            positions = {n: _pixels(char_positions[n], char_positions) for n in names}
        else:
            arr = _pixels(char_positions, char_positions)
            if arr.shape != (len(names), 2):
                raise InputError(f"char_positions: expected shape ({len(names)}, 2), got {arr.shape}")
            positions = dict(zip(names, arr))
        bad = [n for n, v in positions.items() if v.shape != (2,) or not np.isfinite(v).all()]
        if bad:
            raise InputError(f"char_positions: expected finite (x, y) pixels, got {', '.join(bad)}")
    return names, parents, order, positions


def _pixels(value, whole) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"char_positions: expected (x, y) pixels per joint, got {whole!r}") from None


def _character_parts(names, parents, order, positions) -> Dict[str, Tuple[Optional[str], Optional[str], str, str]]:
    """Character joint -> (part, side, variant, "name" or "topology"). A joint whose name says no part
    takes the next part down its parent's chain; its side, if the name has none, from the drawing (the
    character faces the viewer: its right is the picture's left)."""
    out = {}
    for n in order:
        parsed = parse_joint_name(n)
        if parsed.part is not None:
            part, side = parsed.part, parsed.side
            if part in ARM or part in LEG:
                side = side or _side_from_drawing(n, parents, positions)
            out[n] = (part, side, parsed.variant, "name")
            continue
        p = parents[n]
        ppart, pside, pvar, _ = out[p] if p is not None else (None, None, "", "")
        part = side = None
        if p is None:
            part = "root"
        elif ppart in _NEXT:
            part, side = _NEXT[ppart], pside
        elif ppart in ("chest", "spine", "pelvis", "root") and positions is not None:
            d = positions[n] - positions[p]
            if ppart in ("chest", "spine") and d[1] < 0 and abs(d[0]) < abs(d[1]):
                part = "neck"
            elif ppart in ("pelvis", "root") and d[1] < 0 and abs(d[0]) < abs(d[1]):
                part = "chest"
            else:
                part = "shoulder" if ppart in ("chest", "spine") else "thigh"
                side = parsed.side or _side_from_drawing(n, parents, positions)
        if part in ARM or part in LEG:
            side = parsed.side or side
            if side is None:
                part = None
        out[n] = (part, side, parsed.variant or pvar, "topology")
    return out


def _side_from_drawing(n, parents, positions) -> Optional[str]:
    if positions is None or parents[n] is None:
        return None
    anchor = parents[n]
    while parents[anchor] is not None and parse_joint_name(anchor).side is not None:
        anchor = parents[anchor]
    dx = positions[n][0] - positions[anchor][0]
    return "R" if dx < 0 else "L" if dx > 0 else None


# -- the mapping -----------------------------------------------------------------------------------

def map_joints(bvh: BVHMotion, char_names, char_parents, *, char_positions=None, overrides=None) -> JointMapping:
    """Map each joint of a drawn character to the BVH joint at the same place on the body.

    Args:
        bvh: the clip (:func:`torchretarget.io.bvh.load_bvh`); its skeleton and rest pose are used.
        char_names: the character's joints (AnimatedDrawings ``char_cfg.yaml`` names or any other).
        char_parents: ``{joint: parent or None}`` or a sequence aligned with ``char_names`` of parent
            names, None, or indices (-1 for the root).
        char_positions: optional ``{joint: (x, y)}`` or ``(K, 2)`` pixels (x right, y down), used for
            the side of joints whose names do not say it and to tell a quadruped's front legs.
        overrides: optional ``{character joint: BVH joint or None}`` applied last (see
            :func:`load_joint_overrides` for the YAML file).

    Returns:
        A :class:`JointMapping`; :meth:`JointMapping.describe` is the table to print.

    Raises:
        InputError: the character's names, parents or positions are malformed, or an override names
            a joint that is in neither skeleton.
    """
    names, parents, order, positions = _check_character(char_names, char_parents, char_positions)
    body = _Body(bvh)
    parts = _character_parts(names, parents, order, positions)
    notes: List[str] = []
    char_head = any(p == "head" for p, _, _, _ in parts.values())
    sided = {}
    for n, (p, s, v, _) in parts.items():
        if p in ARM or p in LEG:
            sided.setdefault((p, s), set()).add(v)
    arms_n = max((len(v) for (p, _), v in sided.items() if p == "shoulder"), default=0)
    legs_n = max((len(v) for (p, _), v in sided.items() if p == "thigh"), default=0)
    quadruped = legs_n >= 2 and arms_n == 0
    front = _front_variants(parts, positions) if quadruped else set()
    if arms_n > 1:
        notes.append(f"{arms_n} arms a side: each arm of a side takes that side's BVH arm (they move together)")
    if quadruped:
        if front:
            notes.append(f"four legs: the hind legs take the BVH legs of their side, the front legs ({', '.join(sorted(front))}) "
                         "those of the other side (diagonal pairs move together, as in a trot); the trunk and neck "
                         "follow the root (a standing human's spine does not drive a horizontal back)")
        else:
            notes.append("four legs, front and hind not told apart (no f/b names, no positions): each takes its side's BVH leg")

    joints: Dict[str, Optional[str]] = {}
    reasons: Dict[str, str] = {}
    for n in names:
        part, side, variant, how = parts[n]
        target = None
        if part in ("root", "pelvis", "chest"):
            target = body.parts.get((part, None))
        elif part == "spine":
            target = body.spine_between() if body.spine_between() is not None else body.parts.get(("chest", None))
        elif part == "neck":
            # AnimatedDrawings' "neck" marks the middle of the head: with no head joint it takes the BVH head.
            target = body.parts.get(("neck" if char_head else "head", None), body.parts.get(("neck", None)))
        elif part == "head":
            target = body.parts.get(("head", None))
        elif part is not None and side is not None:
            if quadruped and part in LEG and front and variant in front:
                side, how = ("L" if side == "R" else "R"), "topology"
            target = body.parts.get((part, side))
        if quadruped and front and part in ("chest", "spine", "neck", "head"):
            target = None
        if target is None and part is None:
            target = _same_name(n, bvh, body)
            how = "name" if target is not None else how
        joints[n] = bvh.names[target] if target is not None else None
        reasons[n] = _reason(n, part, how, target, body) if target is not None else "unmapped"

    if overrides:
        for n, b in _check_overrides(overrides, bvh.names, names, "overrides").items():
            joints[n] = b
            reasons[n] = "override"
    return JointMapping(joints=joints, reasons=reasons, parents=dict(parents), notes=tuple(notes))


def _same_name(n: str, bvh: BVHMotion, body: _Body) -> Optional[int]:
    """A BVH joint whose name reads as the character joint's (a part we have no word for: "tail")."""
    mine = parse_joint_name(n)
    for j, other in enumerate(body.parsed):
        if other.key and other.key == mine.key and other.side == mine.side and not bvh.is_end_site[j]:
            return j
    return None


def _reason(n: str, part: Optional[str], how: str, target: int, body: _Body) -> str:
    if how == "topology":
        return "topology"
    mine, theirs = parse_joint_name(n), body.parsed[target]
    if theirs.key.rstrip("s") == mine.key.rstrip("s") and theirs.side == mine.side:
        return "name"
    if theirs.part is not None and (theirs.part == part or _GROUPS.get(theirs.part, 0) == _GROUPS.get(part, 1)):
        return "synonym"
    return "topology"


def _front_variants(parts, positions) -> set:
    """The variants of a four-legged character's front legs: by name (f, front, fore), else the legs
    whose thighs are nearer the neck (or chest) in the drawing."""
    variants = {v for p, s, v, _ in parts.values() if p == "thigh"}
    named = {v for v in variants if v in _FRONT}
    if named:
        return named
    if positions is None or len(variants) != 2:
        return set()
    anchor = next((n for n, (p, *_r) in parts.items() if p == "neck"), None) \
        or next((n for n, (p, *_r) in parts.items() if p == "chest"), None)
    if anchor is None:
        return set()
    dist = {}
    for n, (p, s, v, _) in parts.items():
        if p == "thigh":
            dist.setdefault(v, []).append(float(np.linalg.norm(positions[n] - positions[anchor])))
    return {min(dist, key=lambda v: np.mean(dist[v]))}


def _check_overrides(overrides, bvh_names, char_names, where: str) -> Dict[str, Optional[str]]:
    if not isinstance(overrides, Mapping):
        raise InputError(f"{where}: expected a mapping {{character joint: BVH joint or null}}, got "
                         f"{type(overrides).__name__}")
    out = {}
    for n, b in overrides.items():
        if n not in char_names:
            raise InputError(f"{where}: character joint {n!r} does not exist (the character's joints: "
                             f"{', '.join(char_names)})")
        if b is not None and (not isinstance(b, str) or b not in bvh_names):
            raise InputError(f"{where}: {n}: BVH joint {b!r} does not exist (the BVH's joints: {', '.join(bvh_names)})")
        out[n] = b
    return out


def load_joint_overrides(path, bvh_names, char_names) -> Dict[str, Optional[str]]:
    """Read a YAML file ``{character_joint: bvh_joint or null}`` that overrides any part of a mapping.

    Raises:
        InputError: the file is missing, is not YAML or not a mapping, or names a character joint or a
            BVH joint that does not exist (naming the file and the joint).
    """
    import yaml

    path = pathlib.Path(path)
    text = read_text(path, "joint-mapping file")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(f"{path}: invalid YAML{at}: {getattr(exc, 'problem', None) or exc}") from None
    if data is None:
        return {}
    return _check_overrides(data, list(bvh_names), list(char_names), str(path))
