"""A scripted planner for Efficient Delivery: the reference line of what good play reaches.

It is not a learner. It reads the raw state (the env's `info`) and plans routes with the exact rules
of the benchmark card: deliveries, recharging before the battery runs out, and accelerator detours
when they pay. At the defaults it delivers about 13 packages per episode on the evaluation seeds,
without crashing.

Design
------
* **Exact step distances.** Tables of the fewest steps from every (cell, boost_left) to every goal,
  built once per `EnvConfig` by a recursion over the boost left (an unboosted move is one cell, so
  that layer is the Manhattan distance): entering the delivery location ends the move, the station
  counts only where a step ends, the border stops a move. The way home is also tabulated without
  entering the current delivery location (entering it is a delivery, scored by the routes to it).
  Tables for one (accelerator, delivery location) pair, built when the pair appears and cached,
  give the fewest steps through the accelerator's cell (the pickup move runs on, then the next
  `boost_steps` steps are boosted) and how many of them follow the pickup, which tells the boost
  left on arrival.
* **Routes.** From a state the planner scores each route to the current delivery location: direct,
  through the accelerator, through the station, accelerator then station, station then
  accelerator, and waiting on the station until a route is safe. A route must not run the battery
  out on the way, and once the package is dropped the UAV must still be able to get home, or the
  battery must outlast the episode. The direct route's table leaves the accelerator out; the
  one-step simulation below credits a pickup on the way.
* **Lookahead over the random spawns.** A route is worth one delivery plus the expected deliveries
  after it, read from a table built once per config by dynamic programming over the state after a
  delivery (cell, battery, steps left): the next delivery location is uniform over the free cells
  and is reached directly or through the station. A leg's cost is its steps averaged over where the
  new accelerator may lie (straight there, or through the accelerator). This decides between
  recharging now and one more delivery first, and it skips the trip home near the end. The boost
  left after a delivery counts as `BOOST_VALUE` extra steps of time and battery per boosted step.
* **Safety.** After a delivery the new delivery location and accelerator are unknown: a boosted move
  into the new delivery location is cut short, and a pickup can make a boosted UAV overshoot the
  station. The share of spawns that would leave the battery short of the way home is a risk that
  costs `RISK_PENALTY`; a state that cannot get home scores `-CRASH_PENALTY`.
* **Acting.** Each step every action is simulated one step with the exact rules (a pickup or a
  delivery on the way included) and the action whose next state has the best route wins; ties go to
  the lowest action index. Nothing is random.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
from functools import lru_cache
from typing import Any

import numpy as np
import pandas as pd

from prefmorl_cli.config import from_dict
from prefmorl_cli.envs.delivery import EnvConfig, neighbour_cells
from prefmorl_cli.training.evaluation import play_episodes

#: Value (in deliveries) of a state that cannot avoid a crash before the episode ends.
CRASH_PENALTY = 1000.0
#: Steps of time and battery that one boosted step left after a delivery is worth (none at speed 1).
BOOST_VALUE = 0.75
#: Cost (in deliveries, on top of the rest of the episode) of a crash that a new spawn may force.
RISK_PENALTY = 100.0
_DEFAULT_ENV = EnvConfig()
_INF = 10**6
_KEY = 1024  # lexicographic key: total steps * _KEY + steps after the pickup


class _Tables:
    """Step-distance tables and post-delivery values of one `EnvConfig` (built once, cached)."""

    def __init__(self, config: EnvConfig) -> None:
        size = config.size
        self.config = config
        self.size = size
        self.cells = size * size
        self.station = config.station[0] * size + config.station[1]
        self.capacity = config.battery_capacity
        self.episode_length = config.episode_length
        self.boost = config.boost_steps
        self.speed = config.boost_speed
        self.boost_value = BOOST_VALUE if self.speed > 1 else 0.0  # at speed 1 a boost changes nothing
        self.can_stay = config.station[0] in (0, size - 1) or config.station[1] in (0, size - 1)
        self._pair_tables: dict[tuple[int, int, int], Any] = {}
        self._build_moves()
        self._build_distances()
        self._build_values()

    # -- moves -------------------------------------------------------------------------------------

    def _build_moves(self) -> None:
        size, cells, speed = self.size, self.cells, self.speed
        rows, cols = np.divmod(np.arange(cells), size)
        nxt = neighbour_cells(size)
        self.next_list = nxt.tolist()  # -1: the border blocks the move
        # Cells entered by a boosted move, in order (-1 once the border stops it), and where it ends.
        path = np.full((cells, 4, speed), -1, dtype=np.int64)
        cur = np.tile(np.arange(cells)[:, None], (1, 4))
        alive = np.ones((cells, 4), dtype=bool)
        for j in range(speed):
            step = nxt[cur, np.arange(4)[None, :]]
            alive &= step >= 0
            path[:, :, j] = np.where(alive, step, -1)
            cur = np.where(alive, step, cur)
        self.path = path
        self.boosted_end = cur
        self.manhattan = np.abs(rows[:, None] - rows[None, :]) + np.abs(cols[:, None] - cols[None, :])

    # -- distances ---------------------------------------------------------------------------------

    def _build_distances(self) -> None:
        """`dist[k, g, c]`: fewest steps from c with boost k to deliver at g; `home[k, c]`: to the station."""
        cells, boost = self.cells, self.boost
        dist = np.empty((boost + 1, cells, cells), dtype=np.int64)
        home = np.empty((boost + 1, cells), dtype=np.int64)
        dist[0] = self.manhattan
        home[0] = self.manhattan[self.station]
        # hit[g, c, a]: the boosted move a from c enters g (and so ends there).
        hit = np.zeros((cells, cells, 4), dtype=bool)
        c_idx, a_idx = np.meshgrid(np.arange(cells), np.arange(4), indexing="ij")
        for j in range(self.speed):
            entered = self.path[:, :, j]
            ok = entered >= 0
            hit[entered[ok], c_idx[ok], a_idx[ok]] = True
        end = self.boosted_end
        diag = np.arange(cells)
        for k in range(1, boost + 1):
            rest = dist[k - 1][:, end]  # (g, c, a)
            dist[k] = 1 + np.where(hit, 0, rest).min(axis=2)
            dist[k][diag, diag] = 0
            rest_home = np.where(end == self.station, 0, home[k - 1][end])
            home[k] = 1 + rest_home.min(axis=1)
            home[k][self.station] = 0
        # home_past[k, g, c]: the same while the delivery location g waits, which ends a move that
        # enters it (the delivery lands the UAV there; what comes next is not planned for).
        home_past = np.empty((boost + 1, cells, cells), dtype=np.int64)
        home_past[0] = home[0][None, :]
        cut_end = np.where(hit, diag[:, None, None], end[None, :, :])  # (g, c, a)
        for k in range(1, boost + 1):
            rest = np.take_along_axis(home_past[k - 1], cut_end.reshape(cells, -1), axis=1).reshape(
                cut_end.shape
            )
            home_past[k] = 1 + np.where(cut_end == self.station, 0, rest).min(axis=2)
            home_past[k][:, self.station] = 0
        # home_with[k, a, c]: the same while the accelerator lies at a: entering it boosts the next
        # `boost` steps, which can make the station harder to hit exactly (a boosted move overshoots).
        home_with = np.empty((boost + 1, cells, cells), dtype=np.int64)
        for a in range(cells):
            avoid = self._avoiding_bfs(self.station, a)
            home_with[0, a] = np.minimum(avoid, self.manhattan[a] + home[boost][a])
        land = np.where(end == self.station, 0, home[boost][end])  # (c, act): after a pickup move
        for k in range(1, boost + 1):
            rest = np.where(end == self.station, 0, home_with[k - 1][:, end])  # (a, c, act)
            home_with[k] = 1 + np.where(hit, land[None, :, :], rest).min(axis=2)
            home_with[k][:, self.station] = 0
        # risk[k, c, b]: share of the cells where a new delivery location, plus the share where a new
        # accelerator, would leave battery b short of the way home from c with boost k.
        free = np.ones((cells, cells), dtype=bool)  # (g, c)
        free[diag, diag] = False
        free[self.station, :] = False
        batteries = np.arange(self.capacity + boost + 1)
        risk = np.zeros((boost + 1, cells, len(batteries)))
        spawns = np.maximum(free.sum(axis=0), 1)[:, None]
        for table in (home_past, home_with):
            for k in range(boost + 1):
                short = (table[k][:, :, None] > batteries[None, None, :]) & free[:, :, None]  # (g, c, b)
                risk[k] += short.sum(axis=0) / spawns
        self.risk_list = np.minimum(risk, 1.0).tolist()
        # home_clear[k, g, c]: the way home that does not enter the delivery location g (entering
        # it is a delivery, which the routes to g score).
        home_clear = np.empty((boost + 1, cells, cells), dtype=np.int64)
        for g in range(cells):
            home_clear[0, g] = self._avoiding_bfs(self.station, g)
        for k in range(1, boost + 1):
            rest = np.where(end == self.station, 0, home_clear[k - 1][:, end])  # (g, c, act)
            home_clear[k] = np.minimum(1 + np.where(hit, _INF, rest).min(axis=2), _INF)
            home_clear[k][:, self.station] = 0
        self.dist = dist
        self.home = home
        self.home_clear = home_clear
        self.dist_list = dist.tolist()
        self.home_list = home.tolist()
        self.home_clear_list = home_clear.tolist()

    def _avoiding_bfs(self, source: int, blocked: int, also: int = -1) -> np.ndarray:
        """Unboosted steps from every cell to `source` without entering `blocked` or `also` (-1: none)."""
        out = [_INF] * self.cells
        out[source] = 0
        queue = deque([source])
        nxt = self.next_list
        while queue:
            cell = queue.popleft()
            d = out[cell] + 1
            for n in nxt[cell]:
                if n >= 0 and n != blocked and n != also and out[n] == _INF:
                    out[n] = d
                    queue.append(n)
        return np.array(out, dtype=np.int64)

    def _cached(self, key: tuple[int, int, int], build: Callable[[], Any]) -> Any:
        found = self._pair_tables.get(key)
        if found is None:
            if len(self._pair_tables) >= 4096:
                self._pair_tables.clear()
            found = self._pair_tables[key] = build()
        return found

    def through(
        self, accel: int, target: int, to_station: bool = False
    ) -> tuple[list[list[int]], list[list[int]]]:
        """Fewest steps to deliver at `target` (or to reach the station) picking up the accelerator first.

        Returns `(total[k][c], after[k][c])`: the steps from cell c with boost k, and how many of them
        follow the pickup step (`_INF` when impossible). On the way to the delivery location, entering
        it before the pickup is not this route; on the way to the station it ends the move.
        """
        return self._cached(
            (accel, target, int(to_station)), lambda: self._build_through(accel, target, to_station)
        )

    def home_avoiding(self, accel: int, target: int) -> list[list[int]]:
        """`steps[k][c]` to the station entering neither the accelerator's cell nor the delivery location."""
        return self._cached((accel, target, 2), lambda: self._build_home_avoiding(accel, target))

    def _build_home_avoiding(self, accel: int, target: int) -> list[list[int]]:
        speed, station = self.speed, self.station
        layer = self._avoiding_bfs(station, accel, target)
        layers = [layer]
        if self.boost > 0:
            invalid = (self._positions(accel) < speed) | (self._positions(target) < speed)
            end = self.boosted_end
            for _ in range(self.boost):
                rest = np.where(end == station, 0, layers[-1][end])
                step = np.where(invalid, _INF, np.minimum(1 + rest, _INF)).min(axis=1)
                step[station] = 0
                layers.append(step)
        return [x.tolist() for x in layers]

    def _positions(self, cell: int) -> np.ndarray:
        """(cells, 4): at which cell of each boosted move `cell` is entered (`speed`: not entered)."""
        hit = self.path == cell
        return np.where(hit.any(axis=2), hit.argmax(axis=2), self.speed)

    def _build_through(
        self, accel: int, goal: int, to_station: bool
    ) -> tuple[list[list[int]], list[list[int]]]:
        boost, speed = self.boost, self.speed
        after_pickup = self.home_clear[boost][goal] if to_station else self.dist[boost][goal]
        reach = self._avoiding_bfs(accel, goal)
        total = np.where(reach < _INF, reach + after_pickup[accel], _INF)
        after = np.where(reach < _INF, after_pickup[accel], _INF)
        totals, afters = [total], [after]
        if boost > 0:
            pos_a, pos_g = self._positions(accel), self._positions(goal)
            # Entering the delivery location delivers: before the pickup, or on the way to the station,
            # that is not this route.
            invalid = (pos_g < pos_a) | (to_station & (pos_g < speed))
            picked = (pos_a < speed) & ~invalid
            same_step = picked & (pos_g < speed)  # pickup, then the delivery in the same move
            end = self.boosted_end
            pick_after = np.where(same_step, 0, after_pickup[end])
            if to_station:
                pick_after = np.where(end == self.station, 0, pick_after)
            pick_total = 1 + pick_after
            for _ in range(1, boost + 1):
                prev_total, prev_after = totals[-1], afters[-1]
                move_total = np.minimum(1 + prev_total[end], _INF)
                tot = np.where(picked, pick_total, move_total)
                aft = np.where(picked, pick_after, prev_after[end])
                tot = np.where(invalid, _INF, tot)
                aft = np.where(tot >= _INF, _INF, np.minimum(aft, _KEY - 1))
                key = (tot * _KEY + aft).min(axis=1)
                totals.append(key // _KEY)
                afters.append(key % _KEY)
                afters[-1] = np.where(totals[-1] >= _INF, _INF, afters[-1])
                totals[-1] = np.minimum(totals[-1], _INF)
        return [t.tolist() for t in totals], [a.tolist() for a in afters]

    # -- values after a delivery -------------------------------------------------------------------

    def _expected_travel(self) -> np.ndarray:
        """Steps from x to deliver at g, less what the new accelerator saves, averaged over its cells.

        From x (unboosted) either straight to g, or through the accelerator a, counting the boost
        left on arrival as `boost_value` steps each; the accelerator is uniform over the cells that are not
        the station, x or g. Rounded to whole steps, at least one.
        """
        cells, station = self.cells, self.station
        plain = self.manhattan
        if self.boost == 0:
            return plain.copy()
        boosted = self.dist[self.boost]  # (g, a): from a with a fresh boost to g
        after = boosted - self.boost_value * np.maximum(self.boost - boosted, 0)  # (g, a)
        allowed = np.ones((cells, cells), dtype=bool)  # (g, a)
        allowed[:, station] = False
        allowed[np.arange(cells), np.arange(cells)] = False
        mean = np.empty((cells, cells))
        for x in range(cells):
            best = np.minimum(plain[x][:, None], plain[x][None, :] + after)  # (g, a)
            ok = allowed.copy()
            ok[:, x] = False
            mean[x] = (best * ok).sum(axis=1) / np.maximum(ok.sum(axis=1), 1)
        return np.maximum(np.rint(mean), 1).astype(np.int64)

    def _build_values(self) -> None:
        """`value[L, x, b]`: expected deliveries in L steps after a delivery at x with battery b.

        The next delivery location g is uniform over the free cells; it is reached directly or
        through the station (`wait[L, g]`: at the station with a full battery, go now or wait),
        each leg costing `_expected_travel` steps; the way home is the Manhattan distance.
        """
        cells, cap, station = self.cells, self.capacity, self.station
        batteries = cap + self.boost + 1
        horizon = self.episode_length + self.boost
        dist = self._expected_travel()
        to_home = self.manhattan[station]
        value = np.zeros((horizon + 1, cells, batteries))
        wait = np.zeros((horizon + 1, cells))
        valid = np.ones((cells, cells), dtype=bool)
        valid[:, station] = False
        valid[np.arange(cells), np.arange(cells)] = False
        weight = valid / np.maximum(valid.sum(axis=1, keepdims=True), 1)
        b = np.arange(batteries)
        left_b = b[None, :, None] - dist[:, None, :]  # (x, b, g) battery on arrival
        left_b_idx = np.clip(left_b, 0, batteries - 1)
        goal_idx = np.arange(cells)[None, None, :]
        safe_battery = left_b >= to_home[None, None, :]
        home_ok_b = to_home[:, None] <= b[None, :]  # (x, b)
        start_left = cap - dist[station]  # battery on arrival at g from the station
        start_safe_b = start_left >= to_home
        not_station = np.arange(cells) != station
        for steps in range(1, horizon + 1):
            # At the station: go now, or wait one step.
            rest = steps - dist[station]
            go = (rest >= 0) & (start_left >= 1) & not_station
            safe = start_safe_b | (start_left > rest)
            gain = 1 + value[np.clip(rest, 0, None), np.arange(cells), np.clip(start_left, 0, None)]
            now = np.where(go & safe, gain, -CRASH_PENALTY)
            wait[steps] = np.maximum(wait[steps - 1], now)
            # After a delivery at x: the next location directly, or through the station.
            rest = steps - dist  # (x, g)
            in_time = rest >= 0
            arrive = in_time[:, None, :] & (left_b >= 1)
            safe = safe_battery | (left_b > rest[:, None, :])
            gain = 1 + value[np.clip(rest, 0, None)[:, None, :], goal_idx, left_b_idx]
            direct = np.where(arrive & safe, gain, np.where(in_time[:, None, :], -CRASH_PENALTY, 0.0))
            home_rest = steps - to_home
            home_ok = home_ok_b & (home_rest >= 0)[:, None]
            via = wait[np.clip(home_rest, 0, None)]  # (x, g)
            via = np.where(
                home_ok[:, :, None],
                via[:, None, :],
                np.where(home_rest < 0, 0.0, -CRASH_PENALTY)[:, None, None],
            )
            value[steps] = (np.maximum(direct, via) * weight[:, None, :]).sum(axis=2)
        self.value_list = value.tolist()
        self.max_battery = batteries - 1
        self.horizon = horizon


@lru_cache(maxsize=16)
def _tables(config: EnvConfig) -> _Tables:
    return _Tables(config)


class Planner:
    """A deterministic scripted player that reads the full state; see the module's docstring."""

    def __init__(self, env_config: EnvConfig = _DEFAULT_ENV) -> None:
        self.config = env_config
        self.tables = _tables(env_config)

    # -- public helpers ----------------------------------------------------------------------------

    def steps_to(self, cell: tuple[int, int], boost_left: int, goal: tuple[int, int]) -> int:
        """Fewest steps from `cell` with `boost_left` to deliver at `goal` (entering it ends the move)."""
        tb = self.tables
        return tb.dist_list[min(boost_left, tb.boost)][self._flat(goal)][self._flat(cell)]

    def steps_home(self, cell: tuple[int, int], boost_left: int) -> int:
        """Fewest steps from `cell` with `boost_left` to end a step on the station."""
        tb = self.tables
        return tb.home_list[min(boost_left, tb.boost)][self._flat(cell)]

    def act(self, state: Mapping[str, Any]) -> int:
        """The action for one env's raw state (the `info` dict of `EfficientDelivery`)."""
        accel = state.get("accel")
        return self.act_flat(
            self._flat(state["uav"]),
            self._flat(state["target"]),
            -1 if accel is None else self._flat(accel),
            int(state["battery"]),
            int(state["boost_left"]),
            int(state["t"]),
        )

    def act_flat(self, cell: int, target: int, accel: int, battery: int, boost: int, t: int) -> int:
        """`act` on flat cells (row * size + col; the accelerator -1 when absent)."""
        best_action, best_value = 0, -np.inf
        for action in range(4):
            q = self._action_value(cell, target, accel, battery, boost, t, action)
            if q > best_value + 1e-9:
                best_action, best_value = action, q
        return best_action

    # -- internals ---------------------------------------------------------------------------------

    def _flat(self, rc: Any) -> int:
        return int(rc[0]) * self.tables.size + int(rc[1])

    def _action_value(
        self, cell: int, target: int, accel: int, battery: int, boost: int, t: int, action: int
    ) -> float:
        tb = self.tables
        t += 1
        battery -= 1
        speed = 1
        if boost > 0:
            speed = tb.speed
            boost -= 1
        delivered = False
        nxt = tb.next_list
        for _ in range(speed):
            n = nxt[cell][action]
            if n < 0:
                break
            cell = n
            if cell == accel:
                accel = -1
                boost = tb.boost
            if cell == target:
                delivered = True
                break
        left = tb.episode_length - t
        if cell == tb.station:
            battery = tb.capacity
        elif battery <= 0:
            return (1.0 if delivered else 0.0) - CRASH_PENALTY
        if delivered:
            return 1.0 + self._after_delivery(cell, battery, boost, left)
        return self._state_value(cell, target, accel, battery, boost, left)

    def _after_delivery(self, cell: int, battery: int, boost: int, left: int) -> float:
        """Expected further deliveries after dropping a package at `cell` (-CRASH_PENALTY if unsafe)."""
        if left <= 0:
            return 0.0
        tb = self.tables
        risk = 0.0
        if battery <= left:
            if battery < tb.home_list[boost][cell]:
                return -CRASH_PENALTY
            risk = tb.risk_list[boost][cell][min(battery, tb.max_battery)]
        # The boost left counts as extra time and battery: `boost_value` steps per boosted step, and
        # at least the steps it saves on the way home (so that a safe state reads a safe value).
        extra = tb.boost_value * boost
        whole = int(extra)
        frac = extra - whole
        saved = tb.home_list[0][cell] - tb.home_list[boost][cell]
        v = tb.value_list
        top_l, top_b = tb.horizon, tb.max_battery
        if saved > extra:
            b = min(battery + saved, top_b)
            lo = v[min(left + whole, top_l)][cell][b]
            hi = v[min(left + whole + 1, top_l)][cell][b]
        else:
            lo = v[min(left + whole, top_l)][cell][min(battery + whole, top_b)]
            hi = v[min(left + whole + 1, top_l)][cell][min(battery + whole + 1, top_b)]
        value = lo + frac * (hi - lo)
        return value - risk * (value + RISK_PENALTY)  # a crash loses the rest of the episode, and more

    def _arrive(self, target: int, steps: int, battery: int, boost_after: int, left: int) -> float:
        """Value of a route that delivers after `steps` steps with `battery` before it (-inf: too late)."""
        if steps > left:
            return -np.inf
        battery -= steps
        if battery < 1:
            return -CRASH_PENALTY
        return 1.0 + self._after_delivery(target, battery, boost_after, left - steps)

    def _state_value(self, cell: int, target: int, accel: int, battery: int, boost: int, left: int) -> float:
        """Best route value from a state before the delivery at `target`."""
        if left <= 0:
            return 0.0
        tb = self.tables
        best = -np.inf
        steps = tb.dist_list[boost][target][cell]
        best = max(best, self._arrive(target, steps, battery, max(0, boost - steps), left))
        if accel >= 0:
            total, after = tb.through(accel, target)
            steps = total[boost][cell]
            if steps < _INF:
                best = max(
                    best, self._arrive(target, steps, battery, max(0, tb.boost - after[boost][cell]), left)
                )
        home_via, boost_home = _INF, 0
        if accel >= 0:
            home = tb.home_avoiding(accel, target)[boost][cell]
            total, after = tb.through(accel, target, to_station=True)
            home_via = total[boost][cell]
            if home_via < _INF:
                boost_home = max(0, tb.boost - after[boost][cell])
        else:
            home = tb.home_clear_list[boost][target][cell]
        if home <= battery and home <= left:
            best = max(best, self._at_station(target, accel, max(0, boost - home), left - home))
        if home_via <= battery and home_via <= left:
            best = max(best, self._at_station(target, -1, boost_home, left - home_via))
        if battery > left or min(home, home_via) <= battery:
            best = max(best, 0.0)  # no delivery in time, but no crash either
        return best if best > -np.inf else -CRASH_PENALTY

    def _at_station(self, target: int, accel: int, boost: int, left: int) -> float:
        """Best route value on the station with a full battery: go now, or wait there and go later.

        Waiting pays only when no route is safe yet (a far delivery location and no accelerator to
        make the round trip): then the UAV leaves as soon as the end of the episode is near enough.
        It waits by moving into the border, or, on a station off the border, by stepping off and back.
        """
        tb = self.tables
        cap, station, full = tb.capacity, tb.station, tb.boost
        total, after = tb.through(accel, target) if accel >= 0 else (None, None)
        best = 0.0  # stay until the end
        for wait in range(0, left, 1 if tb.can_stay else 2):
            k, steps_left = max(0, boost - wait), left - wait
            steps = tb.dist_list[k][target][station]
            value = self._arrive(target, steps, cap, max(0, k - steps), steps_left)
            if total is not None:
                steps = total[k][station]
                if steps < _INF:
                    boost_after = max(0, full - after[k][station])
                    value = max(value, self._arrive(target, steps, cap, boost_after, steps_left))
            best = max(best, value)
            if value >= 1.0:
                break
        return best


def planner_actions(
    planner: Planner, info: Mapping[str, Any], running: np.ndarray | None = None
) -> np.ndarray:
    """Actions for a batched env from its `info` arrays (envs not `running` get action 0)."""
    size = planner.tables.size
    uav = np.asarray(info["uav"])
    target = np.asarray(info["target"])
    accel = np.asarray(info["accel"])
    cells = (uav[:, 0] * size + uav[:, 1]).tolist()
    targets = (target[:, 0] * size + target[:, 1]).tolist()
    accels = np.where(np.asarray(info["_accel"]), accel[:, 0] * size + accel[:, 1], -1).tolist()
    battery = np.asarray(info["battery"]).tolist()
    boost = np.asarray(info["boost_left"]).tolist()
    t = np.asarray(info["t"]).tolist()
    n = len(cells)
    mask = [True] * n if running is None else np.asarray(running, dtype=bool).tolist()
    actions = np.zeros(n, dtype=np.int64)
    for i in range(n):
        if mask[i]:
            actions[i] = planner.act_flat(cells[i], targets[i], accels[i], battery[i], boost[i], t[i])
    return actions


def evaluate_planner(env_config: EnvConfig, episodes: int = 100, seed: int = 1_000_000) -> pd.DataFrame:
    """The planner on the episodes of `evaluate.evaluate_episodes` (seeds `seed`, `seed + 1`, ...).

    One row per episode with the same columns: episode, seed, deliveries, charges, pickups, crashed,
    length.
    """
    planner = Planner(env_config)
    return play_episodes(
        lambda obs, info, running: planner_actions(planner, info, running), env_config, episodes, seed
    )


def planner_episodes(env_kwargs: Mapping[str, Any], episodes: int, seed: int) -> tuple[pd.DataFrame, Planner]:
    """The task's scripted player (`Task.planner`, `prefmorl eval --planner`): the planner's episodes
    of `evaluate_planner` in a run's world (its env kwargs), and the planner to draw one with."""
    world = from_dict(EnvConfig, dict(env_kwargs))
    return evaluate_planner(world, episodes, seed), Planner(world)


def reference_score(env_kwargs: Mapping[str, Any], episodes: int, seed: int) -> float:
    """The planner's mean deliveries on the episodes of `evaluate_episodes` (the task's reference);
    computed once per world and episodes in a process (`compare` asks it for every run)."""
    return _reference_score(from_dict(EnvConfig, dict(env_kwargs)), episodes, seed)


@lru_cache(maxsize=16)
def _reference_score(env: EnvConfig, episodes: int, seed: int) -> float:
    return float(evaluate_planner(env, episodes, seed)["deliveries"].mean())
