"""Who goes first where routes meet: gap acceptance between cars, kept decisions for pairs with
a long vehicle, the junction boxes not to block, and the breakers of cycles of waits.

One :class:`Junction` per simulation holds every decision (``order``, ``gap_order``) and is the
one place that changes them; :class:`pipeline.simulate.traffic.Traffic` asks it each step how
far each vehicle may drive before it must stop (:meth:`Junction.yield_stop_gaps`,
:meth:`Junction.box_stop_gaps`) and tells it of vehicles that arrive and leave.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipeline.simulate.driving import (
    BOX_LEADER_SPEED,
    CLEAR_MARGIN_S,
    COMFORT_DECEL,
    DECIDE_MIN_M,
    DECIDE_S,
    GAP_MARGIN_S,
    HARD_DECEL,
    HORIZON,
    IDM,
    LONG_VEHICLE_M,
    PATIENCE_S,
    STANDING,
    STOP_MARGIN,
    Following,
    clip,
)
from pipeline.simulate.walkers import WALKER_CLEARANCE_M

if TYPE_CHECKING:
    from pipeline.simulate.traffic import Traffic

#: The decisions of Junction.order and Junction.gap_order: [i, j] > 0: i goes first, < 0: j does, 0:
#: undecided; the size says how firm. DECIDED: a decision that the next step may change (order:
#: any but a final turn; gap_order: i was let go before j last step). FINAL: a final turn (order:
#: of :meth:`Junction._turn_round` and the cycle breakers, kept until released; gap_order: the
#: cycle breaker's turn, lapsing once either is committed). LET_PAST: i let past j, which stands
#: in their zone (until released).
DECIDED, FINAL, LET_PAST = 1, 2, 3


def _wait_key(waited: np.ndarray) -> np.ndarray:
    """(N,) the cycle breakers' order: who has waited longest, ties going to the later arrival."""
    return waited + 1e-6 * np.arange(len(waited))


def _first_of_each_cycle(reach: np.ndarray, can: np.ndarray, key: np.ndarray) -> np.ndarray:
    """(N,) the vehicle that goes first in each cycle of waits (``reach`` (N, N): i's waits lead to
    j; i and j share a cycle where both lead to the other): of those that ``can``, the highest key."""
    best = np.where(reach & reach.T & can[None, :], key[None, :], -np.inf).max(axis=1)
    return can & (key >= best)


def _decide_pairs(order: np.ndarray, first: np.ndarray, firmness: int) -> None:
    """Record in ``order`` that each (i, j) of ``first`` (N, N) has i go first, as firm as
    ``firmness`` (its negation: j goes first), and the mirror decision of (j, i)."""
    order[first] = firmness
    order[first.T] = -firmness


@dataclass(frozen=True)
class _Pairs:
    """(N, N) arrays over the active vehicle pairs (i, j) at their next shared conflict zone,
    seen from i (the transpose: seen from j), and (N,) ones per vehicle."""

    zone: np.ndarray  # i's zone entry, arc length on its route (NaN: no zone left)
    prio: np.ndarray  # i has priority over j there
    d_in: np.ndarray  # i's front to its zone entry
    d_out: np.ndarray  # i's rear to its zone exit
    valid: np.ndarray  # the pair has a zone left (i != j)
    long: np.ndarray  # one of the two is a long vehicle (wide zones, kept decisions)
    t_arrive: np.ndarray  # s until i reaches the zone at its speed
    t_clear: np.ndarray  # s until i has cleared the zone, accelerating from its speed
    t_ahead: np.ndarray  # ... or, where i merges onto j's lanelets, until its front has left it
    t_start: np.ndarray  # s until i would reach the zone accelerating from a standstill
    t_go: np.ndarray  # s until i would reach the zone accelerating from its speed
    merge: np.ndarray  # i drives on j's lanelets past the zone (the two then follow each other)
    t_exit: np.ndarray  # s until i's front reaches the zone's exit (at its speed, or from a standstill)
    can_stop: np.ndarray  # i can still stop comfortably before the zone
    parked: np.ndarray  # (N,) standing in a queue
    first_zone: np.ndarray  # (N,) arc length of the first zone on i's route (its junction entry)
    inside: np.ndarray  # (N,) i is past its first zone (inside the junction)


def _chains(links: np.ndarray) -> np.ndarray:
    """(N, N) bool: a chain of ``links`` (N, N) leads from i to j (of one link or more)."""
    reach = links.astype(np.float32)
    for _ in range(max(1, int(np.ceil(np.log2(max(len(reach), 2)))))):
        reach = np.minimum(reach + reach @ reach, 1.0)
    return reach > 0


class Junction:
    """The decisions of every pair of active vehicles at their next shared conflict zone."""

    def __init__(self, traffic: Traffic) -> None:
        self.traffic = traffic
        #: order[i, j]: who goes first at i's and j's zone (DECIDED, FINAL, LET_PAST for a pair
        #: with a long vehicle): final turns are :meth:`_turn_round`'s (deadlock breaker, inside
        #: over outside, car following) and the cycle breakers'.
        self.order = np.zeros((0, 0), dtype=np.int8)
        #: Gap acceptance's memory between cars (:meth:`_gap_waits`): gap_order[i, j] DECIDED: i
        #: was let go before j last step (-DECIDED: i waited for j), FINAL: the cycle breaker's
        #: turn, LET_PAST: i let past j, which stands in their zone.
        self.gap_order = np.zeros((0, 0), dtype=np.int8)

    def arrived(self) -> None:
        """A vehicle joined the active ones (the last row): nothing decided for it yet."""
        self.order = np.pad(self.order, ((0, 1), (0, 1)))
        self.gap_order = np.pad(self.gap_order, ((0, 1), (0, 1)))

    def keep(self, mask: np.ndarray) -> None:
        """Only the vehicles of ``mask`` (N,) stay: their decisions with each other stay too."""
        self.order = self.order[np.ix_(mask, mask)]
        self.gap_order = self.gap_order[np.ix_(mask, mask)]

    def yield_stop_gaps(self, half: np.ndarray, queued: np.ndarray, following: Following) -> np.ndarray:
        """Distance to the stop line of every conflict zone where another vehicle goes first.

        Between two cars, gap acceptance decides afresh every step (:meth:`_gap_waits`). A pair
        with a long vehicle, whose wide zones can run along whole approaches (a truck beside
        oncoming lanes), keeps decisions taken once, when both come within ``HORIZON`` of their
        zones, until the first has cleared its zone (:meth:`_decide`, turned round where they
        would make vehicles wait for nothing: :meth:`_turn_round`). One breaker then breaks
        the cycles of waits of both kinds (:meth:`_break_mixed_cycles`). Outside a junction a
        vehicle gives way at its entry, never half-way through it.
        """
        n = len(self.traffic.veh.s)
        pairs = pairs_at_zones(self.traffic, half, queued)
        front = (self.traffic.veh.s + half)[:, None]
        must = self._gap_waits(pairs, following)
        if pairs.long.any():  # a long vehicle's wide zones run along whole approaches: kept decisions
            self._decide(pairs)
            self._turn_round(pairs, following)
            must = np.where(pairs.long, (self.order < 0) & (pairs.d_in > 0), must)
        must = self._break_mixed_cycles(pairs, must, following.follows)
        # ... except where it has priority (and lets a minor one clear first): it drives on.
        at_zone = pairs.inside[:, None] | (pairs.prio & ~pairs.prio.T)
        stop_at = np.where(at_zone, pairs.zone, np.fmin(pairs.zone, pairs.first_zone[:, None])) - front
        gap = np.where(must, stop_at - STOP_MARGIN, np.inf)
        return gap.min(axis=1) if n else np.zeros(0)


    def _gap_waits(self, p: _Pairs, following: Following) -> np.ndarray:
        """(N, N) bool: i waits for j at their zone, decided afresh every step (gap acceptance).

        A vehicle that was let go last step and can no longer stop comfortably before the zone
        (or can no longer stop at all, or is in it) is committed: the other waits for it while
        it would still be in the zone on arrival. Otherwise the one without the right of way
        (outside the junction against one inside it, else by the map's priority) waits while
        the other would arrive before it has cleared the zone with ``GAP_MARGIN_S`` to spare;
        between equals the first to arrive goes first. A vehicle looks ``DECIDE_S`` of travel
        plus its stopping distance ahead (at least ``DECIDE_MIN_M``), and does not count one
        queued behind a leader (that one arrives after its leader)."""
        veh = self.traffic.veh
        n = len(veh.s)
        standing = veh.v < STANDING
        live = p.valid & (p.d_out > 0) & (p.d_out.T > 0)
        hard_stop = p.d_in > veh.v[:, None] ** 2 / (2 * HARD_DECEL) + 0.5
        committed = live & ((p.d_in <= 0) | ((self.gap_order > 0) & ~p.can_stop) | ~hard_stop)
        inside = p.inside
        over = np.where(inside[:, None] != inside[None, :], inside[:, None], p.prio & ~p.prio.T)  # i over j
        t_arr = np.where(standing[:, None], p.t_start, p.t_arrive)
        horizon = clip(DECIDE_S * veh.v + veh.v**2 / (2 * COMFORT_DECEL), DECIDE_MIN_M, HORIZON)
        near = live & (p.d_in < horizon[:, None])
        idx = np.arange(n)
        theirs = t_arr.T  # j's arrival at our zone
        first = (theirs < t_arr) | ((theirs == t_arr) & (idx[None, :] < idx[:, None]))  # j arrives first
        # Merging, what matters is the order where the lanes join (the zone's exit): the other's
        # front gets there with GAP_MARGIN_S to spare after my rear, or I wait. (At its zone's
        # entry instead, a ring car 30 m up the merge held an entering car 6 s longer: on the
        # generated roundabout the entering arms queued for a minute.)
        yields = np.where(p.merge, p.t_clear + GAP_MARGIN_S > p.t_exit.T, theirs < p.t_ahead + GAP_MARGIN_S)
        wait = near & ~p.parked[None, :] & np.where(over.T, yields, ~over & first)
        wait |= committed.T & near & (p.t_go < p.t_ahead.T + GAP_MARGIN_S)
        wait &= ~committed & (p.d_in > 0)  # a committed one goes on
        # Turned by the cycle breaker, until the pair is released or one of the two is committed
        # all the same (the one told to wait went on: it may not wait for the other any longer).
        # (3: let past one that stands in the zone, clear of its body: kept until released.)
        firm = np.abs(self.gap_order)
        forced = ((firm == FINAL) & ~committed & ~committed.T) | (firm == LET_PAST)
        wait = np.where(forced, self.gap_order < 0, wait) & live
        wait &= ~following.follows.T  # never wait for one's own follower
        wait &= ~(following.behind.T & inside[:, None])  # inside: nor for one behind on my lanelets
        decided = np.where(forced, self.gap_order, np.where(wait, -DECIDED, DECIDED))
        self.gap_order = np.where(live, decided, 0).astype(np.int8)
        return wait

    def _break_mixed_cycles(self, p: _Pairs, must: np.ndarray, follows: np.ndarray) -> np.ndarray:
        """``must`` (N, N: i waits for j at their zone) with cycles of waits broken: among
        standing vehicles that wait, each for the next (at a zone or behind a leader), round to
        the first, the one that has waited longest past PATIENCE_S goes first where the one it
        waits for could stop before their zone, or stands in it already and i's path keeps clear
        of its body (:meth:`_passes_clear`; it then stays where it stands). Kept until the pair
        is released, in ``gap_order`` (``order`` for a pair with a long vehicle)."""
        veh = self.traffic.veh
        standing = veh.v < STANDING
        if not (standing & (veh.waited > PATIENCE_S)).any():
            return must
        both = standing[:, None] & standing[None, :]
        reach = _chains((must | follows) & both)
        on_cycle = must & both & reach.T & (veh.waited > PATIENCE_S)[:, None]
        flippable = on_cycle & p.can_stop.T
        # Vehicles that each stand in the zone of the next, round a cycle: one may drive on where
        # its path keeps clear of the body of the car it waits for (the zones are wider than that).
        past = on_cycle & ~p.can_stop.T
        for i, j in zip(*np.nonzero(past), strict=True):
            past[i, j] = self._passes_clear(int(i), int(j), p)
        can = (flippable | past).any(axis=1)
        if not can.any():
            return must
        chosen = _first_of_each_cycle(reach, can, _wait_key(veh.waited))[:, None]
        flip, past = flippable & chosen, past & chosen & ~flippable
        for order, mine, firmness in ((self.gap_order, flip & ~p.long, FINAL), (self.order, flip & p.long, FINAL),
                                      (self.gap_order, past & ~p.long, LET_PAST),
                                      (self.order, past & p.long, LET_PAST)):
            _decide_pairs(order, mine, firmness)
        flip |= past
        return (must & ~flip) | flip.T

    def _passes_clear(self, i: int, j: int, p: _Pairs) -> bool:
        """Whether vehicle i, driving on until its rear has left its zone with j, keeps its side
        WALKER_CLEARANCE_M clear of j's body where j stands now (along i's path, every metre).
        A truck's path is where the lone truck drove (its steering lags tight turns: turning off
        Bendplatz's southern approach a truck runs 0.85 m beside its centre line, over a car
        standing 0.6 m clear of it), and on a curve the corners swing out of the band by about
        half-length^2 * curvature / 2."""
        veh = self.traffic.veh
        route = veh.route[i]
        front = veh.s[i] + veh.length[i] / 2
        at = np.arange(front - veh.length[i], min(front + p.d_out[i, j], front + 60.0) + 1.0, 1.0)
        points = self.traffic.index(at, np.full(len(at), route))
        path = self.traffic.rxy[points]  # (K, 2) where i's centre runs
        if veh.length[i] > LONG_VEHICLE_M and self.traffic.truck_route[route]:
            path = self.traffic.truck_drive.poses[route][points - self.traffic.offset[route], :2]
        side = self.traffic.side_distances(path)[j]
        swing = 0.5 * (veh.length[i] / 2) ** 2 * np.abs(self.traffic.rcurv[points])
        return bool((side - swing).min() > (veh.width[i] + veh.width[j]) / 2 + WALKER_CLEARANCE_M)

    def _decide(self, p: _Pairs) -> None:
        """New decisions for pairs that come within HORIZON, and release of settled ones.

        A vehicle that can still stop comfortably gives way to one that cannot; otherwise
        priority (a minor vehicle goes first only if it clears the zone well before the major
        one arrives), else first come first served; a vehicle inside the junction goes before
        those outside it. A vehicle standing in a queue takes part when it leads (its
        decisions lapse meanwhile)."""
        n = len(self.traffic.veh.s)
        d_in_t, d_out_t = p.d_in.T, p.d_out.T  # the same seen from the other vehicle
        cand = p.valid & (p.d_out > 0) & (d_out_t > 0) & (p.d_in < HORIZON) & (d_in_t < HORIZON)
        cand &= ~p.parked[:, None] & ~p.parked[None, :]
        prio, t_arrive, t_clear = p.prio, p.t_arrive, p.t_clear
        first = np.where(prio & ~prio.T, t_arrive <= t_clear.T + CLEAR_MARGIN_S,
                         np.where(prio.T & ~prio, t_clear + CLEAR_MARGIN_S < t_arrive.T, t_arrive <= t_arrive.T))
        first = np.where(p.can_stop & ~p.can_stop.T, False, np.where(~p.can_stop & p.can_stop.T, True, first))
        first = np.where(p.d_in <= 0, True, np.where(d_in_t <= 0, False, first))
        inside = p.inside
        first = np.where(inside[:, None] & ~inside[None, :], True,
                         np.where(~inside[:, None] & inside[None, :], False, first))
        new = cand & (self.order == 0) & np.triu(np.ones((n, n), dtype=bool), 1)
        decided = np.where(new, np.where(first, 1, -1), 0).astype(np.int8)
        self.order = self.order + decided - decided.T
        # Release pairs whose first vehicle has cleared its zone, or that are no longer relevant.
        done = ((self.order > 0) & (p.d_out <= 0)) | ((self.order < 0) & (d_out_t <= 0)) | ~p.valid
        done |= (self.order < 0) & p.parked[None, :] & (d_in_t > 0)
        done |= done.T
        self.order[done] = 0

    def _turn_round(self, p: _Pairs, following: Following) -> None:
        """Turn round the decisions that would make a vehicle wait for nothing. Each flips a pair
        only where the one that must now wait still can (it stands outside the zone, or can stop
        comfortably before its line), so no two vehicles drive in together.

        - A vehicle with priority takes its turn back from a minor one that was let go first
          (it would clear the zone well before) but no longer would, and can still stop
          comfortably before its stop line (it slowed at its give-way line, or waits there).
        - A vehicle does not wait for one without priority over it that stands at another
          give-way line (waiting for a third vehicle) when it clears the zone before that one
          could reach it from a standstill.
        - Deadlock breaker: between two standing vehicles, the one that has waited longer goes
          first. Waiting times order vehicles strictly, so no cycle of waits survives. Final
          until the pair is released: the two rules above never turn it back.

        Then :meth:`_break_cycles` breaks longer cycles, and :meth:`_settle` applies the rules
        that car following and the junction make final.
        """
        veh = self.traffic.veh
        standing = veh.v < STANDING
        d_in_t = p.d_in.T
        in_zone = (p.valid & (p.d_in <= 0) & (p.d_out > 0)).any(axis=1)
        may_flip = (d_in_t > 0) & ~in_zone[None, :] & standing[None, :]  # j stands outside the zone
        may_flip &= ~(p.inside[None, :] & ~p.inside[:, None])  # never hold up one inside for one outside
        over_me = p.prio.T & ~p.prio  # j has priority over i
        waiting = (self.order < 0) & may_flip
        soft = waiting & (self.order > -FINAL)
        held = ((self.order < 0) & (p.d_in > 0)).sum(axis=1)  # the zones each vehicle waits at
        held_elsewhere = held[None, :] - ((self.order.T < 0) & (d_in_t > 0))  # ... other than ours
        late = p.t_go <= p.t_clear.T + CLEAR_MARGIN_S
        before_line = veh.v[None, :] ** 2 / (2 * COMFORT_DECEL) + 1.0 < p.d_in.T - STOP_MARGIN
        turn = (self.order == -DECIDED) & p.prio & ~p.prio.T & before_line & late
        turn |= soft & ~over_me & (held_elsewhere > 0) & (p.t_clear < p.t_start.T) & (p.d_in > 0)
        turn &= ~turn.T
        _decide_pairs(self.order, turn, DECIDED)
        key = _wait_key(veh.waited)
        stuck = (self.order < 0) & may_flip & (veh.waited[:, None] > PATIENCE_S) & (key[:, None] > key[None, :])
        stuck &= ~stuck.T
        _decide_pairs(self.order, stuck, FINAL)
        self._break_cycles(p, may_flip, following.follows, key, standing)
        self._settle(p, following, standing)

    def _settle(self, p: _Pairs, following: Following, standing: np.ndarray) -> None:
        """The last word on each pair, after :meth:`_turn_round`'s rules:

        - A vehicle does not wait for one that queues (a chain of leaders, ``following.follows``)
          behind a standing vehicle that waits for it, where their zone lies beyond that
          vehicle's rear: it cannot arrive before the one it waits for does, which waits in turn.
        - Whatever was decided before, a vehicle inside the junction does not wait for one
          outside it that stands before their zone (the decision was taken before it entered).
        - Inside a junction, a vehicle never waits for one that drives behind it on its own
          lanelets (``following.behind``: i behind j), which could only pass it by driving
          through it. (Outside, the one ahead may itself wait at its line: car following keeps
          order.)
        - Anywhere, a vehicle never waits for the one that follows it (i's leader is j by its
          body on i's lanelets): car following, or the box rule, holds that one behind it, a
          cycle of waits that no rule above sees.
        """
        half = self.traffic.veh.length / 2
        waits_for = (self.order < 0) & (p.d_in > 0) & standing[:, None]  # (K, I): k stands, waits for i
        if waits_for.any():
            queues = _chains(following.follows)  # (J, K): j queues behind k
            beyond = p.d_in[:, :, None] > (following.rear - half[:, None])[:, None, :]  # (J, I, K)
            blocked = (queues[:, None, :] & waits_for.T[None, :, :] & beyond).any(axis=2)  # (J, I)
            release = (self.order < 0) & blocked.T & p.can_stop.T
            _decide_pairs(self.order, release, DECIDED)
        d_in_t = p.d_in.T
        entered = (self.order < 0) & p.inside[:, None] & ~p.inside[None, :] & standing[None, :] & (d_in_t > 0)
        _decide_pairs(self.order, entered, FINAL)
        behind = following.behind
        tail = behind & ~behind.T & p.valid & p.inside[None, :]
        _decide_pairs(self.order, tail, -FINAL)
        ahead_waits = following.follows.T & (self.order < 0)
        _decide_pairs(self.order, ahead_waits, FINAL)

    def _break_cycles(self, p: _Pairs, may_flip: np.ndarray, follows: np.ndarray, key: np.ndarray,
                      standing: np.ndarray) -> None:
        """Deadlock breaker for cycles of any length: standing vehicles that wait, each for the
        next, at a zone or behind their leader (``follows``), round to the first. In each such
        cycle the vehicle that has waited longest of those that may go first (they wait at a
        zone for one that stands outside it, past PATIENCE_S) goes first, final until released.
        The pairwise rule of :meth:`_turn_round` sees only cycles of two, and its final
        decisions, kept while the vehicles move up, can close longer ones."""
        veh = self.traffic.veh
        if not (standing & (veh.waited > PATIENCE_S)).any():
            return
        at_zone = (self.order < 0) & (p.d_in > 0)
        waits = (at_zone | follows) & standing[:, None] & standing[None, :]
        reach = _chains(waits)
        flippable = at_zone & waits & reach.T & may_flip & (veh.waited > PATIENCE_S)[:, None]
        can = flippable.any(axis=1)
        if not can.any():
            return
        chosen = _first_of_each_cycle(reach, can, key)
        flip = flippable & chosen[:, None]
        _decide_pairs(self.order, flip, FINAL)


    def box_stop_gaps(self, half: np.ndarray, gap: np.ndarray, v_lead: np.ndarray) -> np.ndarray:
        """Distance to the entry of the next junction box of every vehicle whose leader (at
        ``gap``, slower than BOX_LEADER_SPEED) leaves it no room past the box's exit: it waits
        outside instead of stopping inside, where it would block crossing traffic (and the
        crossing traffic, in turn, its own leader: a gridlock). inf where it may go on."""
        veh = self.traffic.veh
        n = len(veh.s)
        front = veh.s + half
        box_in, box_out = self.traffic.box_in[veh.route], self.traffic.box_out[veh.route]  # (N, B)
        ahead = box_in > front[:, None]
        k = np.argmax(ahead, axis=1)
        b_in, b_out = box_in[np.arange(n), k], box_out[np.arange(n), k]
        with np.errstate(invalid="ignore"):  # inf - inf where there is no leader or no box: not blocked
            room = front + gap - b_out  # from the box exit to the leader rear
        blocked = ahead.any(axis=1) & np.isfinite(gap) & (room < 2 * half + IDM.s0) & (v_lead < BOX_LEADER_SPEED)
        return np.where(blocked & (b_in - front < HORIZON), b_in - front - 1.0, np.inf)


def pairs_at_zones(traffic: Traffic, half: np.ndarray, queued: np.ndarray) -> _Pairs:
    """Every pair of active vehicles at their next shared conflict zone, as :class:`_Pairs`
    (``half``: the vehicles' half lengths; ``queued``: those close behind a leader)."""
    veh = traffic.veh
    n = len(veh.s)
    s_i, h_i, v_i = veh.s[:, None], half[:, None], veh.v[:, None]
    long = (veh.length[:, None] > LONG_VEHICLE_M) | (veh.length[None, :] > LONG_VEHICLE_M)
    zone, leave, prio, merge = pair_zones(traffic, half, long)
    d_in = zone - (s_i + h_i)
    d_out = leave - (s_i - h_i)
    # Merging, i is ahead of j once its front has passed the exit (j then follows it).
    d_exit = leave - (s_i + h_i)
    d_ahead = np.where(merge, d_exit, d_out)
    a = veh.accel[:, None]
    first_zone = np.where(veh.length > LONG_VEHICLE_M, traffic.first_conflict_wide[veh.route],
                          traffic.first_conflict[veh.route])
    v2, two_a, pace = v_i**2, 2 * a, np.maximum(v_i, 1.0)
    to_in, to_exit = np.maximum(d_in, 0.0), np.maximum(d_exit, 0.0)

    def accelerating(d: np.ndarray) -> np.ndarray:  # s to drive d >= 0 accelerating from v_i
        return (np.sqrt(v2 + two_a * d) - v_i) / a

    return _Pairs(zone=zone, prio=prio, d_in=d_in, d_out=d_out,
                  valid=np.isfinite(zone) & ~np.eye(n, dtype=bool), long=long,
                  parked=queued & (veh.v < STANDING),
                  t_arrive=to_in / pace,
                  t_clear=accelerating(np.maximum(d_out, 0.0)),
                  t_ahead=accelerating(np.maximum(d_ahead, 0.0)),
                  t_start=np.sqrt(2 * to_in / a),
                  t_go=accelerating(to_in),
                  merge=merge, t_exit=np.where(v_i < STANDING, np.sqrt(2 * to_exit / a), to_exit / pace),
                  can_stop=d_in > v2 / (2 * COMFORT_DECEL) + 1.0,
                  first_zone=first_zone, inside=veh.s + half > first_zone)


def pair_zones(traffic: Traffic, half: np.ndarray, long: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(N, N) zone entry, exit and priority of every vehicle pair at the next contact of
    their routes that neither has cleared yet, and whether i merges onto j's lanelets past
    it (wide zones where ``long``, (N, N): a pair with a long vehicle; NaN / False where none
    is left)."""
    veh = traffic.veh
    ri, rj = veh.route[:, None], veh.route[None, :]
    spans, flags = traffic.close_spans[ri, rj], traffic.close_flags[ri, rj]  # (N, N, Z, 2)
    if long.any():
        spans = np.where(long[..., None, None], traffic.wide_spans[ri, rj], spans)
        flags = np.where(long[..., None, None], traffic.wide_flags[ri, rj], flags)
    enter, leave, prio, merge = spans[..., 0], spans[..., 1], flags[..., 0], flags[..., 1]
    with np.errstate(invalid="ignore"):
        d_out = leave - (veh.s - half)[:, None, None]
        live = np.isfinite(enter) & (d_out > 0) & (d_out.transpose(1, 0, 2) > 0)
        d_in = enter - (veh.s + half)[:, None, None]
        # Of the contacts both still have to clear, the one the later of the two reaches
        # first: where two routes meet twice, the order along one route is not the other's.
        later = np.where(live, np.fmax(d_in, d_in.transpose(1, 0, 2)), np.inf)
    k = np.argmin(later, axis=2)
    some = live.any(axis=2)
    rows = np.arange(len(k))[:, None]
    cols = rows.T
    pick = [a[rows, cols, k] for a in (enter, leave, prio, merge)]
    return np.where(some, pick[0], np.nan), np.where(some, pick[1], np.nan), some & pick[2], some & pick[3]
