"""The map the classical decision-makers plan on: every movement's path through the junction, where pairs of
paths conflict, and who yields to whom.

It is read from the SUMO network the env ships for a junction type (``intersection_gym/networks``), i.e. prior
knowledge of the road layout, like a map on board; nothing here reads the running simulation.

- :class:`LanePath`: one movement (entry arm, manoeuvre) as a densely resampled centreline: in-lane, the
  junction's internal lane(s), out-lane; arc-length ``s`` in metres from the start of the in-lane.
- Conflicts: two movements conflict where SUMO's junction request table says so (``foes``). The *conflict zone*
  is where their centrelines come closer than :data:`CONFLICT_WIDTH`; it is an arc-length interval on each path.
  Paths that end on the same out-lane *merge*: their zone ends where they join.
- Right of way: SUMO's ``response`` bits (link *i* must yield to link *j*), which encode the junction type's rules
  (``priority``: the east-west road is major, turning rules between the minor arms; ``right_before_left``: yield
  to the vehicle from the right; ``allway_stop``: everybody yields, resolved by arrival order at run time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from xml.etree import ElementTree

import numpy as np

from intersection_gym.geometry import ARM_DIRECTIONS

MANOEUVRES = ("right", "straight", "left")  # SUMO's link order per incoming lane (dir r, s, l)
ARM_ORDER = ("north", "east", "south", "west")  # SUMO's link order of the incoming lanes
CONFLICT_WIDTH = 2.5  # m: centrelines closer than this put two 1.8 m wide cars in contact (0.7 m margin)
SAMPLE_STEP = 0.25  # m between resampled centreline points
DEFAULT_VEHICLE_LENGTH = 5.0  # m: background vehicles' length (SUMO's passenger default; not observed)


def _polyline(shape: str) -> np.ndarray:
    return np.array([p.split(",") for p in shape.split()], dtype=np.float64)


def _resample(points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step`` metres along a polyline (both ends kept) and their arc-lengths."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    points = points[keep]
    cum = np.concatenate([[0.0], np.cumsum(seg[seg > 1e-9])])
    s = np.append(np.arange(0.0, cum[-1], step), cum[-1])
    return np.stack([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1])], axis=1), s


@dataclass(frozen=True)
class LanePath:
    """One movement's centreline, resampled every :data:`SAMPLE_STEP` m.

    :param arm: entry arm; ``manoeuvre``: ``right``, ``straight`` or ``left``; ``link``: SUMO link index.
    :param points: ``(P, 2)`` centreline points (m, intersection frame); ``s``: their arc-lengths.
    :param headings: ``(P,)`` direction of travel at each point (rad, counter-clockwise from east).
    :param box_entry: arc-length where the path enters the junction box (the stop line); ``box_exit`` where it
        leaves it (start of the out-lane).
    :param speed_limit: ``(P,)`` lane speed limit (m/s) at each point (lower on the junction's turning lanes).
    """

    arm: str
    manoeuvre: str
    link: int
    points: np.ndarray
    s: np.ndarray
    headings: np.ndarray
    box_entry: float
    box_exit: float
    speed_limit: np.ndarray

    @property
    def exit_arm(self) -> str:
        return exit_arm_of(self.arm, self.manoeuvre)

    def pose_at(self, s: float) -> tuple[np.ndarray, float]:
        """Centreline point and heading at arc-length ``s`` (clamped to the path)."""
        s = min(max(float(s), 0.0), float(self.s[-1]))
        x, y = np.interp(s, self.s, self.points[:, 0]), np.interp(s, self.s, self.points[:, 1])
        i = min(int(np.searchsorted(self.s, s, side="right")), len(self.s) - 1)
        return np.array([x, y]), float(self.headings[max(i - 1, 0)] if i == len(self.s) - 1 else self.headings[i])

    def project(self, xy: np.ndarray, s_min: float = 0.0, s_max: float = math.inf) -> tuple[float, float, float]:
        """Nearest centreline point to ``xy`` with arc-length in ``[s_min, s_max]``: (s, distance, heading)."""
        lo = int(np.searchsorted(self.s, s_min))
        hi = max(int(np.searchsorted(self.s, s_max, side="right")), lo + 1)
        d = np.hypot(self.points[lo:hi, 0] - xy[0], self.points[lo:hi, 1] - xy[1])
        i = int(d.argmin())
        return float(self.s[lo + i]), float(d[i]), float(self.headings[lo + i])

    def speed_limit_between(self, s_from: float, s_to: float) -> float:
        """Lowest lane speed limit on ``[s_from, s_to]`` (m/s)."""
        lo = int(np.searchsorted(self.s, s_from))
        hi = max(int(np.searchsorted(self.s, s_to, side="right")), lo + 1)
        return float(self.speed_limit[lo:hi].min())


@dataclass(frozen=True)
class ConflictZone:
    """Where two movements' paths overlap: ``[ego_start, ego_end]`` on the first path's arc-length and
    ``[foe_start, foe_end]`` on the second's. ``merge``: both end on the same out-lane (the zone ends where
    they join; behind that it is car following)."""

    ego_start: float
    ego_end: float
    foe_start: float
    foe_end: float
    merge: bool


@dataclass(frozen=True)
class IntersectionMap:
    """Paths, conflict zones and right of way of one junction type. Build with :func:`intersection_map`.

    :param paths: ``paths[(arm, manoeuvre)]``.
    :param zones: ``zones[(path_a, path_b)]`` for every conflicting ordered pair of movement keys.
    :param yields: ``(a, b)`` in ``yields`` means movement ``a`` must yield to movement ``b`` (SUMO's response).
    """

    junction_type: str
    junction_half_size: float
    lane_width: float
    paths: dict[tuple[str, str], LanePath]
    zones: dict[tuple[tuple[str, str], tuple[str, str]], ConflictZone]
    yields: frozenset = field(default_factory=frozenset)

    def arm_of(self, xy: np.ndarray) -> str:
        """The arm a point outside the junction box lies on."""
        return max(ARM_DIRECTIONS, key=lambda arm: float(np.dot(ARM_DIRECTIONS[arm], xy)))


def exit_arm_of(arm: str, manoeuvre: str) -> str:
    """Exit arm of a movement (right-hand traffic)."""
    i = ARM_ORDER.index(arm)
    # Travelling from north (southwards): right is west, straight south, left east; ARM_ORDER is clockwise.
    return ARM_ORDER[(i + {"right": -1, "straight": 2, "left": 1}[manoeuvre]) % 4]


def _bits(text: str, n: int) -> set[int]:
    """Link indices set in a SUMO request bit string (rightmost character is link 0)."""
    return {n - 1 - k for k, c in enumerate(text) if c == "1"}


@cache
def intersection_map(junction_type: str) -> IntersectionMap:
    """The map of the network shipped for ``junction_type`` (cached)."""
    path = resources.files("intersection_gym.networks") / f"intersection_{junction_type}.net.xml"
    root = ElementTree.fromstring(path.read_text())
    lanes = {lane.get("id"): lane for edge in root.iter("edge") for lane in edge.iter("lane")}
    centre = root.find("junction[@id='centre']")
    shape = _polyline(centre.get("shape"))
    half = float(np.abs(shape).max())
    lane_width = float(lanes["south_in_0"].get("width", 3.2))
    internal_next = {c.get("from"): c.get("via") for c in root.iter("connection") if c.get("from", "").startswith(":")}

    paths: dict[tuple[str, str], LanePath] = {}
    for link, (arm, manoeuvre) in enumerate((a, m) for a in ARM_ORDER for m in MANOEUVRES):
        out_edge = f"{exit_arm_of(arm, manoeuvre)}_out"
        conn = next(c for c in root.iter("connection") if c.get("from") == f"{arm}_in" and c.get("to") == out_edge)
        chain, via = [lanes[f"{arm}_in_0"]], conn.get("via")
        while via:  # the junction's internal lane(s); a major-road left turn has two, with a waiting point between
            chain.append(lanes[via])
            via = internal_next.get(via.rsplit("_", 1)[0])
        chain.append(lanes[f"{out_edge}_0"])
        pieces, limits = [], []
        for lane in chain:
            pts, _ = _resample(_polyline(lane.get("shape")), SAMPLE_STEP)
            pts = pts[1:] if pieces else pts  # drop the joint shared with the previous lane
            pieces.append(pts)
            limits.append(np.full(len(pts), float(lane.get("speed"))))
        points = np.vstack(pieces)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        d = np.diff(points, axis=0)
        headings = np.append(np.arctan2(d[:, 1], d[:, 0]), math.atan2(d[-1, 1], d[-1, 0]))
        box_entry = float(s[len(pieces[0]) - 1])
        box_exit = float(s[len(points) - len(pieces[-1]) - 1])
        paths[(arm, manoeuvre)] = LanePath(arm, manoeuvre, link, points, s, headings, box_entry, box_exit,
                                           np.concatenate(limits))

    keys = list(paths)
    n = len(keys)
    requests = {int(r.get("index")): r for r in centre.iter("request")}
    foes = {i: _bits(r.get("foes"), n) for i, r in requests.items()}
    yields = frozenset((keys[i], keys[j]) for i, r in requests.items() for j in _bits(r.get("response"), n))
    zones = {}
    for i, a in enumerate(keys):
        for j in foes[i]:
            b = keys[j]
            zones[(a, b)] = _conflict_zone(paths[a], paths[b])
    return IntersectionMap(junction_type, half, lane_width, paths, zones, yields)


def _conflict_zone(a: LanePath, b: LanePath) -> ConflictZone:
    """Conflict zone of two conflicting movements from their centrelines inside the box (plus a little margin)."""
    merge = a.exit_arm == b.exit_arm
    ia = (a.s >= a.box_entry - 1.0) & (a.s <= a.box_exit + (0.0 if merge else 1.0))
    ib = (b.s >= b.box_entry - 1.0) & (b.s <= b.box_exit + (0.0 if merge else 1.0))
    pa, pb = a.points[ia], b.points[ib]
    sa, sb = a.s[ia], b.s[ib]
    dist = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=-1)
    close = dist < CONFLICT_WIDTH
    if not close.any():  # SUMO calls them foes although they pass wider apart: a zone around the nearest point
        k, m = np.unravel_index(int(dist.argmin()), dist.shape)
        close = np.zeros_like(close)
        close[max(k - 4, 0):k + 5, max(m - 4, 0):m + 5] = True
    rows, cols = np.nonzero(close)
    return ConflictZone(float(sa[rows].min()), float(sa[rows].max()), float(sb[cols].min()), float(sb[cols].max()),
                        merge)
