"""Waypoints already clear, made flyable and cheaper: tidy, corner repair, prune, polish.

The string pulling (`waypoints.simplify`) leaves waypoints whose segments
keep both rules of `clearance`; the autopilot then flies them with its
corner cuts and acceptance radius (`corners`). This module edits such a
list, a waypoint at a time, so that

- no two waypoints are closer than the radius R and none is (nearly)
  collinear (issue 14: tidy);
- every corner's cut chord keeps the distance rule, corners whose chord fails
  being moved, off the lattice path if need be, to nearby voxel centres where
  it passes (repair);
- no waypoint is left that the flight does without at no extra energy (prune);
- corners move to neighbouring voxel centres while the flight gets cheaper
  (polish), and, in the refinement as flown, two neighbouring corners become one
  where that is cheaper (merge);

each edit accepted only when every new segment and chord still passes both
rules and no chord that passed stops passing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ecoflight_companion.planning.clearance import Keepout, segment_is_clear
from ecoflight_companion.planning.corners import (
    ACCEPTANCE_RADIUS_M,
    COLLINEAR_DEG,
    COLLINEAR_OFFSET_M,
    corner_chord,
    is_collinear,
)
from ecoflight_companion.planning.lattice import MOVES

_MOVES64 = MOVES.astype(np.int64)

#: Relative slack of "costs no more energy" (the string pulling, the edits here): dropping a
#: collinear waypoint changes the sum of the legs' energies by rounding only, either way.
ENERGY_RTOL = 1e-9
#: Tidying may raise the flight's energy by at most this share (it usually lowers it).
TIDY_ENERGY_TOLERANCE = 0.005
#: How many rounds of tidying and corner repair at most (each round only removes or moves).
REFINE_ROUNDS = 6
#: How many feasible replacements a repair collects (nearest first) before it picks by energy.
REPAIR_CHOICES = 6
#: Corner polishing: the step sizes (cells, coarse to fine) and the sweeps per step at most.
POLISH_STEPS = (8, 4, 2, 1)
POLISH_ROUNDS = 3
#: ... and how many of the cheapest moves of a corner it checks against the rules at most.
POLISH_TRIES = 12
#: Merging two corners (`_Refiner.merge`, in the refinement as flown): how many voxels near
#: each, nearest first, it checks against the rules. On the rotorcraft's trials 0-19 of
#: docs/results, 173 of 180 won with 64 (170 without the merge, 174 with all, some 340,
#: which cost 34 ms a plan on the bundled city's route where 64 cost 6; 173 too with
#: centres also along the leg between the two).
MERGE_TRIES = 64


class _CellRules:
    """The rules on a waypoint list of voxel cells (tuples), with segments and points cached."""

    def __init__(self, occ, keepout: Keepout, energy_j, to_metres, radius_m: float,
                 max_turn_deg: float, max_offset_m: float):
        self.occ, self.keepout = occ, keepout
        self.energy_j, self.to_metres = energy_j, to_metres
        self.radius = float(radius_m)
        self.max_turn_deg, self.max_offset_m = max_turn_deg, max_offset_m
        self._segments: dict[tuple, bool] = {}
        self._metres: dict[tuple, np.ndarray] = {}

    # -- the rules, on voxel cells (tuples)

    def m(self, cell: tuple) -> np.ndarray:
        point = self._metres.get(cell)
        if point is None:
            point = self._metres[cell] = np.asarray(
                self.to_metres(np.array([cell], dtype=np.int64))[0], dtype=np.float64)
        return point

    def segment_ok(self, a: tuple, b: tuple) -> bool:
        key = (a, b) if a <= b else (b, a)
        ok = self._segments.get(key)
        if ok is None:
            ok = (a != b and segment_is_clear(self.occ, a, b)
                  and self.keepout.segment_is_clear(self.m(a), self.m(b)))
            self._segments[key] = ok
        return ok

    def chord_ok(self, p: tuple, c: tuple, n: tuple) -> bool:
        if self.radius <= 0:
            return True
        a, b = corner_chord(self.m(p), self.m(c), self.m(n), self.radius)
        return self.keepout.segment_is_clear(a, b)

    def spaced(self, a: tuple, b: tuple) -> bool:
        return math.dist(self.m(a), self.m(b)) >= self.radius

    def collinear(self, p: tuple, c: tuple, n: tuple) -> bool:
        return is_collinear(self.m(p), self.m(c), self.m(n), max_turn_deg=self.max_turn_deg,
                            max_offset_m=self.max_offset_m)

    def energy(self, cells: list) -> float:
        return float(self.energy_j(np.array([self.m(c) for c in cells])))

    def chords_ok(self, w: list, ks) -> list[bool]:
        return [self.chord_ok(w[k - 1], w[k], w[k + 1]) for k in ks if 0 < k < len(w) - 1]

    # -- the rules on an edit: a stretch of the list spliced out, perhaps for a new cell

    def _splice_ok(self, w: list, lo: int, hi: int, new: list, was_ok: dict) -> bool:
        """Whether w[:lo] + new + w[hi+1:] has every new segment clear, every new corner's
        chord clear, and every other corner's chord clear if it was (was_ok: waypoint ->
        its chord was clear)."""
        seq = [w[lo - 1]] + new + [w[hi + 1]]
        for a, b in zip(seq[:-1], seq[1:], strict=False):
            if not self.segment_ok(a, b):
                return False
        trial = w[:lo] + new + w[hi + 1:]
        for k in range(max(lo - 1, 1), min(lo + len(new) + 1, len(trial) - 1)):
            required = lo <= k < lo + len(new) or was_ok.get(trial[k], True)
            if required and not self.chord_ok(trial[k - 1], trial[k], trial[k + 1]):
                return False
        return True

    def _chord_status(self, w: list, around: tuple[int, int] | None = None) -> dict:
        """Waypoint -> whether its corner chord is clear (only for w[lo - 1..hi + 1] when
        around = (lo, hi): the corners an edit of w[lo..hi] can change)."""
        lo, hi = (1, len(w) - 2) if around is None else (max(around[0] - 1, 1),
                                                          min(around[1] + 1, len(w) - 2))
        return {w[k]: self.chord_ok(w[k - 1], w[k], w[k + 1]) for k in range(lo, hi + 1)}

    def failures(self, w: list) -> dict:
        """What still breaks a rule: counts of bad segments, chords, close pairs, collinear."""
        return {
            "segments": sum(not self.segment_ok(a, b) for a, b in zip(w[:-1], w[1:], strict=False)),
            "chords": sum(not ok for ok in self.chords_ok(w, range(1, len(w) - 1))),
            "close": sum(not self.spaced(a, b) for a, b in zip(w[:-1], w[1:], strict=False)),
            "collinear": sum(self.collinear(w[k - 1], w[k], w[k + 1])
                             for k in range(1, len(w) - 1)),
        }


class _Refiner(_CellRules):
    """Tidying, corner repair, pruning and polish of a waypoint list, keeping every rule."""

    def _candidates(self, centre_m: np.ndarray, same_column_as: tuple | None,
                    before: tuple, after: tuple):
        """Free voxels near a point, nearest first, at least the radius from `before` and
        `after` and not collinear with them (only in one column when pinned)."""
        occ = self.occ
        res = self.keepout.resolution
        vres = float(self.to_metres(np.array([[0, 0, 1]]))[0, 2]
                     - self.to_metres(np.array([[0, 0, 0]]))[0, 2])
        reach_h = int(min(8, math.ceil((self.radius + self.keepout.margin_m) / res) + 1))
        reach_down = int(min(8, math.ceil(self.radius / vres) + 1))
        reach_up = int(min(8, math.ceil((self.radius + self.keepout.clearance_m) / vres) + 1))
        cx, cy, cz = (int(math.floor(v)) for v in (centre_m[0] / res, centre_m[1] / res,
                                                    centre_m[2] / vres))
        if same_column_as is not None:
            xs = np.array([same_column_as[0]])
            ys = np.array([same_column_as[1]])
        else:
            xs = np.arange(cx - reach_h, cx + reach_h + 1)
            ys = np.arange(cy - reach_h, cy + reach_h + 1)
        zs = np.arange(cz - reach_down, cz + reach_up + 1)
        gx, gy, gz = (g.ravel() for g in np.meshgrid(xs, ys, zs, indexing="ij"))
        free = occ.is_free(gx, gy, gz)
        gx, gy, gz = gx[free], gy[free], gz[free]
        if not len(gx):
            return []
        c = self.to_metres(np.column_stack([gx, gy, gz]))
        p, n = self.m(before), self.m(after)
        u, v = c - p, n - c
        lu, lv = np.linalg.norm(u, axis=1), np.linalg.norm(v, axis=1)
        spaced = (lu >= self.radius) & (lv >= self.radius) & (lu > 0) & (lv > 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = np.clip(np.sum(u * v, axis=1) / (lu * lv), -1.0, 1.0)
            d = n - p
            t = np.clip((c - p) @ d / max(float(d @ d), 1e-300), 0.0, 1.0)
        turn = np.degrees(np.arccos(cos))
        off = np.linalg.norm(p + t[:, None] * d - c, axis=1)
        keep = spaced & (turn >= self.max_turn_deg) & (off >= self.max_offset_m)
        order = np.flatnonzero(keep)[np.argsort(np.linalg.norm(c[keep] - centre_m, axis=1),
                                                kind="stable")]
        return [(int(gx[i]), int(gy[i]), int(gz[i])) for i in order]

    def replace(self, w: list, lo: int, hi: int, pinned: set, *, must_fix: bool,
                budget_j: float, must_pass: tuple = (), drop_pinned: bool = False,
                drop_only: bool = False, centre_m: np.ndarray | None = None,
                tries: int | None = None) -> list | None:
        """w with w[lo..hi] (interior) replaced by nothing or by one nearby voxel centre,
        keeping every rule (and the spacing); None if nothing works. Nearby: to the
        midpoint of w[lo] and w[hi], or to `centre_m` (metres), the `tries` nearest at
        most (all within reach when None).

        Every segment made must pass both rules and every new corner's chord must
        pass; an old corner's chord must still pass if it did, and must pass if it
        is in `must_pass`. A pinned waypoint (in the set `pinned`) is not
        dropped (unless `drop_pinned`: it is in line), only moved within its column
        (the set then holds its new cell); with `drop_only`, never replaced.
        Unless `must_fix` (a repair, for safety), the flight's energy must stay
        within budget_j, or not rise.
        """
        was_ok = self._chord_status(w, (lo, hi))
        for cell in must_pass:
            was_ok[cell] = True
        held = [w[k] for k in range(lo, hi + 1) if w[k] in pinned]
        if len(held) > 1 and not drop_pinned:
            return None
        before, after = w[lo - 1], w[hi + 1]
        feasible = []
        if (drop_pinned or not held) and self._splice_ok(w, lo, hi, [], was_ok):
            feasible.append(w[:lo] + w[hi + 1:])
        if not feasible and not drop_only:
            mid = 0.5 * (self.m(w[lo]) + self.m(w[hi])) if centre_m is None else centre_m
            others = set(w[:lo]) | set(w[hi + 1:])
            for c in self._candidates(mid, held[0] if held else None, before, after)[:tries]:
                if c in others:
                    continue
                if self._splice_ok(w, lo, hi, [c], was_ok):
                    feasible.append(w[:lo] + [c] + w[hi + 1:])
                    if len(feasible) >= REPAIR_CHOICES:
                        break
        if not feasible:
            return None
        energy, best = min(((self.energy(f), f) for f in feasible), key=lambda s: s[0])
        if not must_fix and energy > budget_j and energy > self.energy(w) * (1 + ENERGY_RTOL):
            return None  # over the budget, and dearer than before the edit
        if held:
            pinned.discard(held[0])
            if len(best) == len(w) - hi + lo:
                pinned.add(best[lo])
        return best

    @staticmethod
    def _sweep(w: list, edit_at) -> tuple[list, bool]:
        """Each interior waypoint in turn: `edit_at(w, k)` gives the edited list or None;
        after an edit the corners around it changed, so look again one step back."""
        changed = False
        k = 1
        while k < len(w) - 1:
            edit = edit_at(w, k)
            if edit is None:
                k += 1
            else:
                w, changed = edit, True
                k = max(1, k - 1)
        return w, changed

    def tidy(self, w: list, pinned: set, budget_j: float) -> tuple[list, bool]:
        """Drop waypoints closer than the radius to a neighbour (or merge the pair), and
        collinear ones (or, where the straight leg would not be clear, move them to a
        nearby voxel where they make a true corner)."""
        def edit_at(w: list, k: int) -> list | None:
            edit = None
            if self.collinear(w[k - 1], w[k], w[k + 1]):
                # in line, a pinned waypoint is no corner: it may go too
                edit = self.replace(w, k, k, pinned, must_fix=False, budget_j=budget_j,
                                    drop_pinned=True, drop_only=True)
                if edit is None:  # the straight leg would not be clear: a true corner near it
                    edit = self.replace(w, k, k, pinned, must_fix=False, budget_j=budget_j)
            if edit is None and self.radius > 0:
                for a, b in ((k, k + 1), (k - 1, k)):
                    if self.spaced(w[a], w[b]):
                        continue
                    for lo, hi in ((k, k), (a, b)):
                        if 1 <= lo and hi <= len(w) - 2:
                            edit = self.replace(w, lo, hi, pinned, must_fix=False,
                                                budget_j=budget_j)
                            if edit is not None:
                                break
                    if edit is not None:
                        break
            return edit

        return self._sweep(w, edit_at)

    def prune(self, w: list, pinned: set) -> tuple[list, bool]:
        """Drop every waypoint that is redundant: without it every rule still holds and the
        flight costs no more (after a polish has moved its neighbours, a corner often is)."""
        def edit_at(w: list, k: int) -> list | None:
            if w[k] in pinned:
                return None
            return self.replace(w, k, k, pinned, must_fix=False, budget_j=self.energy(w),
                                drop_only=True)

        return self._sweep(w, edit_at)

    def merge(self, w: list, pinned: set) -> tuple[list, bool]:
        """Replace two neighbouring corners by one voxel near either of them where the
        flight gets cheaper (`replace`): a leg fewer, which the string pulling and a move
        of one corner at a time cannot find when the leg that skips the first corner clips
        a building unless the second moves too."""
        def edit_at(w: list, k: int) -> list | None:
            if k + 1 > len(w) - 2 or w[k] in pinned or w[k + 1] in pinned:
                return None
            energy_j = self.energy(w)
            edits = [self.replace(w, k, k + 1, pinned, must_fix=False, budget_j=energy_j,
                                  centre_m=self.m(corner), tries=MERGE_TRIES)
                     for corner in (w[k], w[k + 1])]
            costed = [(self.energy(e), e) for e in edits if e is not None]
            if not costed:
                return None
            energy, best = min(costed, key=lambda s: s[0])
            return best if energy < energy_j * (1 - ENERGY_RTOL) else None

        return self._sweep(w, edit_at)

    def repair(self, w: list, pinned: set) -> tuple[list, bool]:
        """Drop or move every corner whose cut chord breaks the distance rule: the corner
        itself, else one of its neighbours (so that it turns less or elsewhere), else the
        corner and a neighbour merged into one."""
        def edit_at(w: list, k: int) -> list | None:
            if self.chord_ok(w[k - 1], w[k], w[k + 1]):
                return None
            corner = w[k]
            edit = self.replace(w, k, k, pinned, must_fix=True, budget_j=math.inf)
            for lo, hi in ((k - 1, k - 1), (k + 1, k + 1), (k - 1, k), (k, k + 1)):
                if edit is not None:
                    break
                if 1 <= lo and hi <= len(w) - 2:
                    must = (corner,) if not lo <= k <= hi else ()
                    edit = self.replace(w, lo, hi, pinned, must_fix=True, budget_j=math.inf,
                                        must_pass=must)
            return edit

        return self._sweep(w, edit_at)

    def polish(self, w: list, pinned: set, local_energy_j=None,
               steps: Sequence[int] = POLISH_STEPS, rounds: int = POLISH_ROUNDS,
               confirm: int = 1) -> tuple[list, bool]:
        """Move corners to neighbouring voxel centres while the flight gets cheaper.

        Coordinate descent: each interior waypoint in turn (not a pinned one) tries
        the 26 lattice moves of `steps` cells (coarse to fine) and takes the
        cheapest that lowers the flight's energy and keeps every rule (segments,
        chords, spacing, no collinear corner; of the POLISH_TRIES cheapest); until no
        move helps, at most `rounds` sweeps per step. `local_energy_j(before [b, 3],
        candidates [n, 3], after [a, 3]) -> [n]`, the energy of the sub-path
        through each candidate up to a constant, ranks the moves in one call; the
        `confirm` best-ranked admissible moves of a corner are costed on the whole flight
        with `energy_j`, and the cheapest is taken if it lowers it (with confirm 1, only
        moves the ranking finds cheaper are tried).
        """
        changed = False
        moves = _MOVES64
        energy_now = self.energy(w)
        for step in steps:
            for _ in range(rounds):
                improved = False
                for k in range(1, len(w) - 1):
                    if w[k] in pinned:
                        continue
                    cands = np.asarray(w[k], dtype=np.int64) + step * moves
                    cands = cands[self.occ.is_free(cands[:, 0], cands[:, 1], cands[:, 2])]
                    if not len(cands):
                        continue
                    lo, hi = max(0, k - 2), min(len(w), k + 3)
                    before = np.array([self.m(c) for c in w[lo:k]]).reshape(-1, 3)
                    after = np.array([self.m(c) for c in w[k + 1:hi]]).reshape(-1, 3)
                    metres = self.to_metres(cands)
                    # spaced from both neighbours and not in line with them (vectorised)
                    p, n = self.m(w[k - 1]), self.m(w[k + 1])
                    u, v = metres - p, n - metres
                    lu, lv = np.linalg.norm(u, axis=1), np.linalg.norm(v, axis=1)
                    ok = (lu >= max(self.radius, 1e-12)) & (lv >= max(self.radius, 1e-12))
                    with np.errstate(invalid="ignore", divide="ignore"):
                        cos = np.clip(np.sum(u * v, axis=1) / (lu * lv), -1.0, 1.0)
                        d = n - p
                        t = np.clip(u @ d / max(float(d @ d), 1e-300), 0.0, 1.0)
                    ok &= np.degrees(np.arccos(cos)) >= self.max_turn_deg
                    ok &= np.linalg.norm(p + t[:, None] * d - metres, axis=1) >= self.max_offset_m
                    if not ok.any():
                        continue
                    cands, metres = cands[ok], np.vstack([metres[ok], self.m(w[k])[None, :]])
                    if local_energy_j is not None:
                        scores = np.asarray(local_energy_j(before, metres, after), float)
                    else:
                        scores = np.array([self.energy_j(np.vstack([before, c[None], after]))
                                           for c in metres])
                    current = scores[-1]
                    # with confirm > 1 the ranking is only a guide: the moves it ranks worse
                    # are tried too, as energy_j may disagree with it
                    better = (np.flatnonzero(scores[:-1] < current - abs(current) * 1e-9)
                              if confirm == 1 else np.arange(len(cands)))
                    if not len(better):
                        continue
                    was_ok = self._chord_status(w, (k, k))
                    order = better[np.argsort(scores[better], kind="stable")]
                    found, tried = None, 0
                    for i in order[:POLISH_TRIES]:
                        c = tuple(int(v) for v in cands[i])
                        if c in w or not self._splice_ok(w, k, k, [c], was_ok):
                            continue
                        trial = w[:k] + [c] + w[k + 1:]
                        energy = self.energy(trial)
                        if energy < energy_now and (found is None or energy < found[1]):
                            found = trial, energy
                        tried += 1
                        if tried == confirm:
                            break  # the best of the admissible moves tried, or none: next corner
                    if found is not None:
                        (w, energy_now), improved, changed = found, True, True
                if not improved:
                    break
        return w, changed


@dataclass(frozen=True)
class Waypoints:
    """The outcome of `waypoints.flight_cells` and `refine_waypoints`.

    cells: int64 [M, 3], the waypoints' voxels (their centres are flown), start first, goal
    last; not all on the lattice path where a corner had to move.
    simplified: how many waypoints the string pulling kept before tidying and repair.
    unresolved: rule -> how many places still break it ("chords", "close", "collinear";
    "segments" is always 0): a corner whose cut chord could not be made clear, a pair
    that could not be spaced, a collinear waypoint that could not go.
    """

    cells: np.ndarray
    simplified: int
    unresolved: dict


def refine_waypoints(
    waypoint_cells: np.ndarray,
    occ,
    keepout: Keepout,
    energy_j: Callable[[np.ndarray], float],
    to_metres: Callable[[np.ndarray], np.ndarray],
    *,
    pinned_cells: Sequence[Sequence[int]] = (),
    acceptance_radius_m: float = ACCEPTANCE_RADIUS_M,
    max_turn_deg: float = COLLINEAR_DEG,
    max_offset_m: float = COLLINEAR_OFFSET_M,
    local_energy_j: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
    polish: bool = True,
    polish_steps: Sequence[int] = POLISH_STEPS,
    polish_rounds: int = POLISH_ROUNDS,
    polish_confirm: int = 1,
    merge: bool = False,
) -> Waypoints:
    """Steps 2-6 of `waypoints.flight_cells` on waypoints already made (voxel cells [M, 3] whose
    segments pass both rules): tidy, repair, and (`polish`) polish them.

    `pinned_cells` are waypoints to keep (see `waypoints.flight_cells`); `polish_steps` and
    `polish_rounds` the polish's step sizes (cells) and sweeps per step, `polish_confirm` how
    many of a corner's best-ranked moves it costs with `energy_j` (`_Refiner.polish`);
    `merge`: after the polish, replace two neighbouring corners by one where `energy_j`
    says that is cheaper (`_Refiner.merge`).
    Returns `Waypoints` (its `simplified` is M).
    """
    w = [tuple(int(v) for v in c) for c in np.asarray(waypoint_cells, dtype=np.int64)]
    refiner = _Refiner(occ, keepout, energy_j, to_metres, acceptance_radius_m, max_turn_deg,
                       max_offset_m)
    if len(w) <= 2:
        return Waypoints(np.array(w, dtype=np.int64).reshape(-1, 3), len(w),
                         refiner.failures(w))
    pinned = {tuple(int(v) for v in c) for c in pinned_cells} & set(w[1:-1])
    budget_j = refiner.energy(w) * (1.0 + TIDY_ENERGY_TOLERANCE)
    simplified = len(w)
    for round_ in range(REFINE_ROUNDS + 1):
        w, tidied = refiner.tidy(w, pinned, budget_j)
        w, repaired = refiner.repair(w, pinned)
        w, pruned = refiner.prune(w, pinned)
        if tidied or repaired or pruned:
            continue
        if not polish or round_ == REFINE_ROUNDS:
            break
        w, polished = refiner.polish(w, pinned, local_energy_j, polish_steps, polish_rounds,
                                     polish_confirm)
        if merge:
            w, merged = refiner.merge(w, pinned)
            polished = polished or merged
        polish = False  # once; then tidy and repair once more if it moved anything
        if not polished:
            break
    return Waypoints(np.array(w, dtype=np.int64), simplified, refiner.failures(w))
